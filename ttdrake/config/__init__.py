"""One typed configuration (Drake's examples/hardware_sim style).

- :mod:`ttdrake.config.scenario`: the :class:`~ttdrake.config.scenario.Scenario` dataclass (the
  YAML schema: world, cameras, robot, controller, learning, plant), ``load_scenario`` (a file,
  then ``--set path.to.field=value`` overrides) and ``dump_scenario``; the shipped scenario files
  in ``ttdrake/config/scenarios/``, one per scenario name.
- :mod:`ttdrake.config.loader`: the one typed loader everything goes through
  (``yaml_load_typed`` with errors that name the file and the dotted field path).
- :mod:`ttdrake.config.latency`, :mod:`ttdrake.config.controller`: the latency and controller
  dataclasses, pure so that the library and the schema use them without importing
  ``ttdrake.systems`` or ``ttdrake.hardware`` (which re-export them).
- :mod:`ttdrake.config.run_args`: ``scenario_to_run_args``, the explicit config objects of the
  simulated or hardware closed loop a scenario describes.

This package imports nothing heavy itself: import from the submodules.
"""
