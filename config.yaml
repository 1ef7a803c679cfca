# twinpick configuration. Every setting, with its unit. Override with --config FILE (a partial
# file of the same shape) or --set section.key=value. Frames: world z up, floor at z = 0.

world:
  table_height: 0.75          # m, table top above the floor
  table_size: [1.0, 1.3]      # m, x and y extent of the table top
  table_center: [0.35, 0.0]   # m, x, y of the table's centre (the robot stands at the origin)
  workspace_x: [0.28, 0.58]   # m, x range objects are placed in
  workspace_y: [-0.24, 0.18]  # m, y range objects are placed in
  bin:
    position: [0.22, 0.40]    # m, x, y of the bin's centre on the table
    yaw: 0.0                  # rad
    inner_extents: [0.28, 0.24, 0.10]  # m, inner length, width, depth
    wall_thickness: 0.01      # m
  time_step: 0.004166666666666667  # s, physics step (1/240)
  gravity: -9.81              # m/s^2, along z

robot:
  name: xarm6                 # xarm6 (xArm6 with gripper) | panda (Franka Panda); see urdf/robots.yaml
  base_position: [0.0, 0.0]   # m, x, y of the base on the table top
  base_yaw: 0.0               # rad

camera:
  width: 640                  # px
  height: 480                 # px
  fx: 615.0                   # px, focal length (RealSense-like colour intrinsics at 640x480)
  fy: 615.0                   # px
  cx: 320.0                   # px, principal point (pixel centres at integer + 0.5)
  cy: 240.0                   # px
  near: 0.1                   # m, near clipping plane
  far: 3.0                    # m, far clipping plane
  eye: [0.05, -0.45, 1.40]    # m, camera position in the world
  target: [0.43, -0.03, 0.75] # m, point the camera looks at
  up: [0.0, 0.0, 1.0]         # world direction shown upward in the image
  noise:
    enabled: true             # simulate a consumer depth camera's errors
    axial_base: 0.0012        # m, sigma_z = base + quadratic * (z - offset)^2
    axial_quadratic: 0.0019   # 1/m
    axial_offset: 0.4         # m
    edge_threshold: 0.02      # m, depth jump to a neighbour that makes a pixel a depth edge
    edge_dropout: 0.4         # probability an edge pixel has no reading
    flying_pixels: 0.2        # probability an edge pixel reads a depth between both sides
    hole_rate: 0.0005         # holes seeded per pixel
    hole_radius: 3.0          # px, radius of each hole
    quantization: 0.0015      # 1/m, disparity step: the depth step is quantization * z^2
    max_range: 3.0            # m, no reading beyond

objects:
  n_objects: 3                # objects placed when --n-objects is not given
  upright_probability: 0.6    # probability an object stands upright, else lies on a side
  min_gap: 0.01               # m, clearance between objects when placed
  max_placement_tries: 50     # tries per object before giving up
  settle_seconds: 1.5         # s, longest simulated settling per placement
  settle_speed: 0.005         # m/s, an object is at rest below this speed

planning:
  timeout_s: 2.0              # s, per query
  range_rad: 0.6              # rad, RRT-Connect extension length (joint-space L2)
  max_joint_step_deg: 1.0     # deg, edge checking: at most this per joint per step
  max_ee_step_m: 0.005        # m, edge checking: at most this TCP motion per step
  recheck_joint_step_deg: 0.25  # deg, dense re-check of output trajectories
  recheck_ee_step_m: 0.001    # m, dense re-check of output trajectories
  smooth_iterations: 100      # shortcut attempts
  smooth_time_s: 0.1          # s, shortcut time budget
  collision_margin: 0.005     # m, clearance required to the environment
  velocity_scale: 1.0         # fraction of the robot's joint velocity limits
  acceleration_scale: 1.0     # fraction of the robot's joint acceleration limits
  dt: 0.01                    # s, trajectory sampling period

session:
  out_root: sessions          # folder for timestamped sessions when --out is not given
