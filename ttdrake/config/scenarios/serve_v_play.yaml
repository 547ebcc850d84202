# Serve, then V-play: drives alternating left / right (+-0.35 m), goal [2.4, 0].
# The paper's simulated world (elastic bounces, no noise) with the simulated plant. Every field
# and its unit: ttdrake/config/scenario.py (Scenario). Load with
# ttdrake.config.scenario.load_scenario(path, ["path.to.field=value", ...]).
world:
  scenario: serve_v_play  # incoming balls: a name of ttdrake.scenarios.SCENARIO_NAMES
  bounce: paper  # the world's bounce model: paper (elastic, no friction) or realistic
  noise: none  # one-step world's noise profile (ttdrake learn): none or robot
  balls:  # the incoming balls (ttdrake.scenarios.play.PlayConfig); T frame
    play:
      serve:  # the opening serve
        x: [2.78, 2.95]  # m, contact point behind the opponent's end line (2.74)
        y: [-0.3, 0.0]  # m, middle to the server's backhand side (-y_T)
        z: [0.08, 0.28]  # m, above the table surface
        v_x: [-6.0, -4.5]  # m/s, towards the robot
        v_y: [-0.5, 0.5]  # m/s, across the table
        v_z: [-2.0, -0.8]  # m/s, down onto the server's half
        w_x: [-10.0, 10.0]  # rad/s, corkscrew spin (about x_T)
        w_y: [-30.0, 30.0]  # rad/s, back (+) / top (-) spin (about y_T)
        w_z: [-40.0, 40.0]  # rad/s, side spin (about z_T)
      drive:  # the drives after it
        x: [2.9, 3.3]  # m, contact point behind the opponent's end line (2.74)
        y: [-0.3, 0.3]  # m, where the opponent stands across the table
        z: [0.15, 0.4]  # m, above the table surface
        v_x: [-7.0, -4.5]  # m/s, towards the robot
        v_z: [1.0, 2.8]  # m/s, rising over the net (topspin brings it down)
        placement: [-0.15, 0.15]  # m, offset of the aim around the placement centre
        w_x: [-15.0, 15.0]  # rad/s, corkscrew spin (about x_T)
        w_y: [-90.0, -20.0]  # rad/s, topspin (about y_T; < 0 is topspin here)
        w_z: [-40.0, 40.0]  # rad/s, side spin (about z_T)
        aim_x: 0.6  # m, x_T at which the straight aiming line reaches the placement
      serve_every: 3  # episode i is a serve when i % serve_every == 0 (0: never)
      placement_centres: [0.35, -0.35]  # m, y_T of the drives' aim, cycled by episode
      goals: [[2.4, 0.0]]  # m, (x_T, y_T) landing points cycled by episode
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
