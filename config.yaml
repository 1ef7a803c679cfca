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

segmentation:
  backend: geometric              # geometric | oracle; geometric: table plane + clustering (default); oracle: simulator masks, debugging only
  geometric:
    seed: 0                       # RANSAC random seed
    plane_distance: 0.006         # m, RANSAC inlier distance to the table plane
    plane_iterations: 200         # RANSAC hypotheses
    plane_samples: 3000           # points sampled for RANSAC
    plane_max_tilt_deg: 25.0      # deg, largest angle of the table normal to world up
    median_px: 5                  # px, median filter of the depth before thresholds (1: none; 3 or 5)
    min_height: 0.004             # m, low threshold: object pixels stand this high above the plane
    seed_height: 0.01             # m, high threshold: an object has pixels this high
    workspace_margin: 0.15        # m, an object (with pixels inside the workspace) may reach this far outside it
    edge_jump: 0.015              # m at 1 m, depth jump between neighbours that separates clusters (scales with depth)
    edge_slope_ratio: 2.5         # a jump must also exceed this times the neighbouring differences
    min_area_m2: 0.00012          # m^2, smallest visible object area (a 3 cm berry shows ~5e-4)
    min_seed_pixels: 10           # px, pixels above seed_height an object needs
    open_px: 2                    # px, radius of the opening that cuts thin bridges
    neck_ratio: 0.35              # split at a neck narrower than this times both sides' widths (0: never)
    float_height: 0.03            # m, a cluster whose lowest part is higher joins the cluster it borders
    crease: 0.006                 # concave crease / small step: second difference of inverse depth over 3 px, relative
    colour_split: 20.0            # Lab units, touching parts split only if their mean colours differ this much (0: never by colour)
    colour_edge: 12.0             # Lab units, colour difference between neighbours that bounds a part
    crease_evidence: 0.3          # share of two parts' boundary that must be a crease or step to split them
    border_px: 3                  # px, boundary band decided by colour where depth cannot
    hole_fill_px: 1500            # px, largest hole (missing or above-table depth) filled
    speck_px: 30                  # px, smaller pieces of a mask are removed

depth:
  backend: filtered               # sensor | filtered; sensor: raw depth; filtered: flying pixels removed, small holes filled, smoothed
  filtered:
    window_px: 5                  # px, odd window of the flying-pixel median
    flying_threshold: 0.005       # m at 1 m, drop depths this far from the local median (scales with depth)
    min_support: 6                # px, valid mask pixels a depth needs in its window
    min_agree: 6                  # px, window pixels (itself included) within the threshold that keep a depth off the median
    hole_max_px: 50               # px, largest hole filled from its neighbours
    smooth_px: 5                  # px, bilateral filter diameter (0: no smoothing)
    smooth_sigma_px: 2.0          # px, bilateral spatial sigma
    smooth_sigma_depth: 0.006     # m, bilateral range sigma: depth differences well above it do not mix
  alignment:
    min_pixels: 50                # px, valid pixels the mask needs to align
    iterations: 5                 # reweighting iterations of the scale-and-shift fit

generation:
  backend: completion             # completion | hull; completion: single-view shape completion (default); hull: convex hull to the table (baseline)
  completion:
    candidates: [box, cylinder_upright, cylinder_lying, sphere, revolution, carve] # candidate shapes: primitives (box, cylinder_upright, cylinder_lying, sphere, revolution) and carve
    voxel_size: 0.004             # m, grid step of symmetric carving
    free_space_margin: 0.005      # m, a surface or mirrored point deeper than this in seen free space contradicts the view
    silhouette_tolerance_px: 1.0  # px, the mask is trusted to within this (segmentation erodes outlines)
    max_violation: 0.03           # largest fraction of mirrored points in free space for the horizontal symmetry plane to be used
    max_violation_vertical: 0.01  # the same for vertical planes (searched over yaw and offset, so more easily fooled)
    fit_distance: 0.004           # m, an observed point this close to a candidate's surface is explained
    violation_weight: 2.0         # score = fit - weight * violation
    primitive_min_fit: 0.85       # a primitive explaining at least this fraction of the observed points ...
    primitive_max_violation: 0.08 # ... with at most this fraction of its surface in seen free space beats the carving
    symmetry_yaw_range: 60.0      # deg, vertical mirror planes are searched with normals within this of the viewing direction
    symmetry_yaw_step: 15.0       # deg, yaw step of that search
    footprint_pad: 0.006          # m, the carved volume extends at most this beyond the observed and mirrored points
    smoothing_iterations: 3       # Taubin smoothing passes on the carved mesh
    max_score_points: 1000        # observed points used for scoring and the symmetry search (a seeded subset)
    max_fit_points: 400           # observed points a primitive is fitted to (a seeded subset)
    score_samples: 2000           # surface samples per candidate for the free-space test
    outlier_depth: 0.01           # m, a depth reading this far off its neighbourhood's median is a flying pixel or background
    table_clearance: 0.005        # m, observed points this close to the support plane are taken for the table (a mask that bleeds onto it)
    cluster_cell: 0.01            # m, observed points are grouped in voxels this size; only the largest connected group is used
    min_points: 30                # fewer observed points is an error
    seed: 0                       # seeds point subsets and surface sampling
  hull:
    below_table: 0.005            # m, observed points lower than this under the support plane are dropped as noise
    min_points: 30                # fewer observed points is an error

grasping:
  sampler: antipodal              # antipodal | centroid; antipodal: friction-cone pairs on the mesh (default); centroid: the paper's perturbations
  antipodal:
    n_candidates: 64              # grasps returned at most
    n_surface_samples: 512        # surface points drawn (area-weighted); each casts one inward ray
    friction_coefficient: 0.5     # mu: both contact normals within atan(mu) of the closing axis
    ray_spread: 0.5               # inward rays are drawn within this fraction of the friction cone around -normal
    approach_angles: 8            # approach directions per pair, evenly spaced around the pair axis from the most top-down one
    max_tilt: 1.6                 # rad, largest angle between the approach and straight down
    standoff: 0.1                 # m, pre-grasp standoff along -approach; the approach over it must be free
    width_margin: 0.005           # m, widths up to max_width minus this
    min_height_above_table: 0.005 # m, the open fingers' lowest point stays this far above the table
    max_pad_shift: 0.01           # m, the TCP may back off this much along -approach (contacts toward the fingertips, at most finger_depth / 2) to keep the fingers off the table
    pad_tolerance: 0.004          # m, a closing pad may meet the object this much before its contact
    clearance_scale: 0.02         # m, palm-to-object gap that earns the full clearance term
    w_align: 1.0                  # weight: contact normals' alignment with the closing axis
    w_centre: 1.0                 # weight: closing line's closeness to the mesh centroid
    w_clearance: 0.5              # weight: free space in front of the palm
    w_top: 1.0                    # weight: top-down approach (cosine to straight down)
    nms_distance: 0.005           # m, a candidate this close to a better one ...
    nms_angle: 0.2                # rad, ... and this close in approach and closing axis is dropped
  centroid:
    n_candidates: 64              # grasps returned at most
    oversample: 8                 # perturbations drawn per grasp returned (infeasible ones are dropped)
    translation_sigma: 0.01       # m, std of the TCP's offset from the centroid (each axis)
    rotation_sigma: 0.1           # rad, std of the tilt away from top-down (about a random horizontal axis); yaw is uniform
    standoff: 0.1                 # m, pre-grasp standoff along -approach
    width_margin: 0.005           # m, widths up to max_width minus this
    min_height_above_table: 0.005 # m, the TCP is raised until the open fingers' lowest point is this far above the table
    clear_top: true               # raise the TCP until the palm is above the mesh's top (False: strictly at the centroid height, as the paper)
    top_margin: 0.005             # m, palm clearance above the mesh's top when clear_top

collision:
  exclusion_samples: 1000         # random configurations sampled to find the link pairs that always touch (computed once, cached)
  cache_dir: ""                   # folder for the cached exclusion list; empty: $TWINPICK_CACHE or ~/.cache/twinpick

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
