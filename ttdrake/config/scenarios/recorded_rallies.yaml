# Incoming balls from recorded rallies (ttdrake.scenarios.recorded; the data in
# $TTDRAKE_DATA_DIR/gdm/rallies.json, else ../shared/data/gdm/rallies.json), goal [2.4, 0].
# The paper's simulated world (elastic bounces, no noise) with the simulated plant. Every field
# and its unit: ttdrake/config/scenario.py (Scenario). Load with
# ttdrake.config.scenario.load_scenario(path, ["path.to.field=value", ...]).
world:
  scenario: recorded_rallies  # incoming balls: a name of ttdrake.scenarios.SCENARIO_NAMES
  bounce: paper  # the world's bounce model: paper (elastic, no friction) or realistic
  noise: none  # one-step world's noise profile (ttdrake learn): none or robot
  balls:  # the incoming balls (ttdrake.scenarios.recorded.RecordedConfig); T frame
    recorded:
      path: null  # rallies.json; null: $TTDRAKE_DATA_DIR/gdm/rallies.json, else ../shared/data/gdm/rallies.json
      allow_serves: true  # also keep recorded serves (one bounce on the server's half)
      goal: [2.4, 0.0]  # m, landing point (x_T, y_T)
      window:  # hittable region on the hitting plane
        z_min: 0.05  # m, lowest ball-centre height above the table surface
        z_max: 0.6  # m, highest ball-centre height above the table surface
        y_max: 0.6  # m, largest |y_T| of the ball centre
        plane_x: -0.2  # m, the hitting plane x_T
cameras:
  calibration: null  # a calibration file (ttdrake calibrate); null: the default rig below
  width: 640  # px
  height: 512  # px
  rate_hz: 150.0  # Hz
robot:
  q_ready: [0.1048, 0.138, -1.6106, -0.1047, 0.8393, -0.0785]  # rad, the ready pose A1..A6
  speed_scale: 1.0  # (0, 1]; 0.1 for first runs on the robot
controller:
  decision_delay_s: 0.03  # s, the decision worker's budget for act() + plan
  change_sigma: 4.0  # decide again when the prediction moved by this many sigma
  hold_action_s: 0.4  # s, from here to the hit a decision only re-aims the stroke in force
  commit_at_swing: true  # no decision whose plan would start in the committed swing
  planner:
    wind_up: true  # wind up at rest, hold, then a fixed-length swing to the hit
    check_collisions: true  # Drake collision queries on every command sample
learning:
  episodes: 200  # balls to learn from (the paper's budget)
  seed: 0  # the agent's and the balls' seed
  agent:
    critic_prior: true  # the model-prior critic; false: the paper's critic
    warmup: 30  # balls of random actions around the pretested action
plant:
  kind: sim  # sim or hardware
  sim:
    cameras: fast  # fast (projected detections) or rendered (RgbdSensor images)
    seed: 0  # the simulated cameras' random draws
