# twinpick configuration. Every setting, with its unit. Override with --config FILE (a partial
# file of the same shape) or --set section.key=value. Frames: world z up, floor at z = 0.

world:
  table_height: 0.75          # m, table top above the floor
  table_size: [1.0, 1.3]      # m, x and y extent of the table top
  table_center: [0.35, 0.0]   # m, x, y of the table's centre (the robot stands at the origin)
  workspace_x: [0.28, 0.58]   # m, x range objects are placed in
  workspace_y: [-0.24, 0.18]  # m, y range objects are placed in
  bin:
    position: [0.22, 0.42]    # m, x, y of the bin's centre on the table
    yaw: 0.0                  # rad
    inner_extents: [0.40, 0.28, 0.12]  # m, inner length, width, depth (a 40 x 28 cm tote: the dev set's eight objects fit, the hammer lying)
    wall_thickness: 0.01      # m
  time_step: 0.004166666666666667  # s, physics step (1/240)
  gravity: -9.81              # m/s^2, along z

robot:
  name: xarm6                 # xarm6 (xArm6 with gripper) | panda (Franka Panda); see urdf/robots.yaml
  base_position: [0.0, 0.0]   # m, x, y of the base on the table top
  base_yaw: 0.0               # rad
  pad_friction: 1.0           # lateral friction of the finger pads (rubber; 0: the URDF's, PyBullet's 0.5); pads listed in urdf/robots.yaml
  pad_spinning_friction: 0.005  # m, torsional friction of the pads about the contact normal (a ~7 mm contact patch; 0: point contacts)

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
  bin_camera:                 # a second camera over the bin, with the camera's intrinsics and noise
    enabled: true             # after each attempt it shows what the bin holds: the runner's judgement of a placement or a drop
    height: 0.9               # m over the table, straight above the bin's centre, looking down (image up: the bin's +y axis); it follows world.bin
    beside: 0.2               # m, it also shows the table this far beside the bin's walls (outside the workspace): objects fallen there are perceived and picked like those in the workspace (0: not looked for)

objects:
  n_objects: 3                # objects placed when --n-objects is not given
  batch: 0                    # objects on the table at a time: the next batch is placed once the runner has none left to try (0: all at once)
  upright_probability: 0.6    # probability an object stands upright, else lies on a side
  min_gap: 0.01               # m, clearance between objects when placed
  max_placement_tries: 500    # tries per object before giving up (most are refused before settling: a crowded table of 8 needs hundreds)
  settle_seconds: 1.5         # s, longest simulated settling per placement
  settle_speed: 0.005         # m/s, an object is at rest below this speed

segmentation:
  backend: geometric              # geometric | oracle | florence2_sam2; geometric: table plane + clustering (default); oracle: simulator masks, debugging only; florence2_sam2: the paper's Florence-2 boxes + SAM2 masks (needs the models extra and weights)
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
    split_cell: 0.01              # m, a mask whose points form separate 3D groups in voxels this size, two or more reaching the table, is split into them (0: never)
    split_outlier: 0.01           # m, points this far off the median-filtered depth (flying pixels, which bridge the gap between objects) are left out of the 3D groups
  florence2_sam2:
    florence_model: florence-community/Florence-2-base  # Florence-2 checkpoint: Hugging Face id or folder (transformers-native, e.g. florence-community/Florence-2-large)
    sam2_model: facebook/sam2.1-hiera-tiny  # SAM2 checkpoint: Hugging Face id or folder (e.g. facebook/sam2.1-hiera-small)
    weights_dir: ""               # folder of downloaded models, looked in before the Hugging Face cache ("": the cache only)
    allow_download: false         # let huggingface_hub download missing weights (false: local files only; HF_HUB_OFFLINE wins)
    device: auto                  # auto | cpu | cuda | cuda:float16 | cuda:float32; auto: CUDA in float16 when available, else the CPU in float32
    task: od                      # od | grounding; od: <OD> boxes, the prompt selects by label and attributes; grounding: the prompt is Florence-2's phrase
    num_beams: 3                  # beam width of Florence-2's generation
    max_new_tokens: 1024          # tokens, longest generated answer
    mask_threshold: 0.0           # logit, SAM2 mask logits above this are the object
    min_depth_pixels: 50          # px, mask pixels with depth a detection needs
    min_workspace_fraction: 0.5   # share of a mask's points that must lie in the workspace
    min_height: 0.005             # m, a detection must reach this high above the table plane (drops the table)
    nms_iou: 0.7                  # a mask overlapping a better one by more than this IoU is a duplicate
    seed: 0                       # RANSAC seed of the table plane

depth:
  backend: filtered               # sensor | filtered | depth_anything_v2; sensor: raw depth; filtered: flying pixels removed, small holes filled, smoothed; depth_anything_v2: the paper's monocular depth aligned to the sensor (needs the models extra and weights)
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
  depth_anything_v2:
    model: depth-anything/Depth-Anything-V2-Metric-Indoor-Small-hf  # checkpoint: Hugging Face id or folder (relative: depth-anything/Depth-Anything-V2-Small-hf)
    weights_dir: ""               # folder of downloaded models, looked in before the Hugging Face cache ("": the cache only)
    allow_download: false         # let huggingface_hub download missing weights (false: local files only; HF_HUB_OFFLINE wins)
    device: auto                  # auto | cpu | cuda | cuda:float16 | cuda:float32; auto: CUDA in float16 when available, else the CPU in float32
    kind: auto                    # auto | metric | relative; metric: median-ratio alignment; relative: scale and shift in inverse depth; auto: the checkpoint's depth_estimation_type

generation:
  backend: completion             # completion | hull | hunyuan3d; completion: single-view shape completion (default); hull: convex hull to the table (baseline); hunyuan3d: Hunyuan3D-2 + FlashVDM (the paper's; the models extra and weights)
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
    hidden_reach: 0.03            # m, the carved volume reaches at most this far (horizontally) from the observed and mirrored points: what hides the rest of the object from the view (a neighbour, the bin's wall) leaves it unknown, not unbounded
    hidden_slope: 0.4             # below an observed or mirrored point, the carved volume reaches at most hidden_pad plus this much horizontally per metre of drop (a downward cone; a lying cylinder's hidden widest line needs 0.37-0.48 at the camera's elevations, the rays graze past the far silhouette at 0.5-1.2): 0 = off
    hidden_pad: 0.004             # m, that cone's radius at the point itself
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
  hunyuan3d:
    model: tencent/Hunyuan3D-2    # Hugging Face id of the weights repository, or a folder holding the subfolders below
    weights_dir: ""               # folder of downloaded models searched for <model>, <owner>--<name> or <name> before the Hugging Face cache
    dit_subfolder: hunyuan3d-dit-v2-0-turbo # the DiT (with its conditioner and VAE): hunyuan3d-dit-v2-0-turbo (distilled), hunyuan3d-dit-v2-0 (50 steps), ...
    vae_subfolder: hunyuan3d-vae-v2-0-turbo # VAE loaded in place of the DiT's own (FlashVDM's turbo VAE); empty: keep the DiT folder's VAE
    variant: fp16                 # weights file model.<variant>.safetensors; empty: model.safetensors
    allow_download: false         # download the two subfolders into the Hugging Face cache when they are not local (HF_HUB_OFFLINE still wins)
    device: auto                  # auto | cpu | cuda | cuda:float16 | cuda:float32; auto: CUDA in float16 when available, else the CPU in float32
    steps: 5                      # flow-matching steps: 3-5 for the distilled turbo DiT, 50 for the base one
    guidance_scale: 5.0           # classifier-free guidance (the turbo DiT takes it as an embedded input instead)
    octree_resolution: 380        # cells, decoding grid cells per axis (finest level)
    decoding: flashvdm            # flashvdm | hierarchical | dense; flashvdm: octree + adaptive key-value selection; hierarchical: octree only; dense: the full grid
    topk_mode: mean               # mean | merge; FlashVDM's key-value selection: top-k by mean similarity, or the union of active tokens
    surface: mc                   # mc | dmc; surface extraction: marching cubes (scikit-image) or differentiable (needs the diso package)
    num_chunks: 200000            # queries, field queries decoded per batch (GPU memory against speed)
    box: 1.01                     # canonical units, the field is decoded in the cube [-box, box]^3
    mc_level: 0.0                 # logit, iso-level of the occupancy logits
    border_ratio: 0.15            # the object fills 1 - this of the conditioning image
    crop_margin: 8                # px, the RGBA crop extends this far around the mask's bounding box
    min_mask_pixels: 64           # px, a smaller mask is an error
    min_points: 30                # fewer observed points is an error (registration needs them)
    watertight_voxels: 128        # voxels, a mesh that hole filling cannot close is re-meshed on a grid of this many voxels along its longest side
    seed: 0                       # seeds the initial latents

registration:
  backend: fpfh_ransac_icp        # fpfh_ransac_icp | icp; fpfh_ransac_icp: initial scale, FPFH + RANSAC with scale, ICP (default, the paper's); icp: ICP only
  fpfh_ransac_icp:
    scale_method: visible_views   # visible_views | bbox_diagonal; initial scale of a canonical mesh: size of its visible side seen from the best-matching views, or the paper's ratio of bounding-box diagonals
    scale_views: 64               # viewing directions tried for the visible-side scale
    scale_best_views: 5           # closest-shape views whose median size ratio is the initial scale
    scale_voxel: 0.006            # m, observed points are averaged on this voxel (area-uniform) for the visible-side scale and view matching
    scale_range: 1.5              # the fitted scale stays within [1/r, r] times the initial scale
    view_samples: 800             # mesh samples whose visibility is computed per view
    mesh_samples: 12000           # area-uniform surface samples of the mesh
    coarse_points: 500            # the coarse level (features, RANSAC, first ICP stage) uses the voxel that leaves about this many points on the mesh
    min_coarse_voxel: 0.003       # m, smallest coarse voxel
    fine_points: 1500             # the fine level (last ICP stage, fit quality) uses the voxel that leaves about this many points on the mesh
    min_fine_voxel: 0.002         # m, smallest fine voxel
    icp_distance: 0.02            # m, largest correspondence distance, first ICP iteration
    icp_fine_distance: 0.005      # m, correspondence distance of the fine stage
    icp_coarse_iterations: 10     # coarse-level iterations, distance shrinking to icp_fine_distance
    icp_iterations: 6             # fine-level iterations
    icp_tolerance: 2.0e-05          # m, a stage stops when no point moves more than this
    backward_weight: 0.3          # ICP weight of the mesh-to-points term (visible mesh samples to their nearest observed points) against the points-to-mesh term
    visible_min_cos: 0.3          # mesh samples seen more obliquely than this cosine (normal to line of sight) are left out of the mesh-to-points term: depth cameras lose them
    rim_tolerance: 0.003          # m, a visible mesh sample this far (or half the level's spacing) across the normal from its nearest observed point starts to be pulled: the rim a depth camera loses
    occlusion_every: 3            # ICP casts rays for the mesh's self-occlusion every this many iterations
    refine_distance: 0.03         # m, first correspondence distance refining an observed-frame mesh
    max_refine_motion: 0.03       # m, an observed-frame mesh whose surface the refinement moves further (RMS distance of the moved surface to the unmoved one) is reported failed
    inlier_distance: 0.005        # m, an observed point within this of the mesh surface is an inlier
    min_fitness: 0.8              # fail below this fraction of inliers
    max_rmse: 0.003               # m, fail above this RMS inlier distance
    quality_points: 2000          # fitness and rmse are measured on at most this many of the observed points (evenly strided)
    min_points: 30                # fewer observed points is an error
    normal_radius: 2.5            # voxels, neighbourhood radius of normal estimation
    normal_max_nn: 30             # at most this many neighbours for a normal
    fpfh_radius: 5.0              # voxels, neighbourhood radius of the FPFH descriptor
    fpfh_max_nn: 30               # at most this many neighbours for a descriptor
    match_k: 3                    # a pair matches when each is among the other's match_k nearest features (1: strict mutual nearest neighbours)
    ransac_max_iterations: 10000  # 3-correspondence samples drawn at most (fixed order: deterministic)
    ransac_confidence: 0.999      # stop once an all-inlier sample was drawn with this probability
    ransac_distance: 1.5          # voxels, a correspondence within this after the transform is an inlier
    ransac_edge_similarity: 0.9   # a sample's three edge-length ratios agree to this factor (scale-invariant)
    ransac_candidates: 20         # RANSAC's best hypotheses by correspondence inliers, each refit on its inliers, that join the search
    view_hypotheses: 16           # views of the mesh with the most similar visible side each give 2 alignment hypotheses beside RANSAC's (0: RANSAC only, as in the paper)
    probed_hypotheses: 24         # hypotheses best by points-to-mesh fitness that get probe_iterations of ICP
    probe_points: 250             # probing works on the voxel that leaves about this many points on the mesh
    probe_iterations: 6           # ICP iterations of each probed hypothesis before they are ranked by agreement
    icp_starts: 2                 # best probed hypotheses that finish the coarse ICP stage; the best result wins
  icp:
    scale_method: visible_views   # visible_views | bbox_diagonal; initial scale of a canonical mesh: size of its visible side seen from the best-matching views, or the paper's ratio of bounding-box diagonals
    scale_views: 64               # viewing directions tried for the visible-side scale
    scale_best_views: 5           # closest-shape views whose median size ratio is the initial scale
    scale_voxel: 0.006            # m, observed points are averaged on this voxel (area-uniform) for the visible-side scale and view matching
    scale_range: 1.5              # the fitted scale stays within [1/r, r] times the initial scale
    view_samples: 800             # mesh samples whose visibility is computed per view
    mesh_samples: 12000           # area-uniform surface samples of the mesh
    coarse_points: 500            # the coarse level (features, RANSAC, first ICP stage) uses the voxel that leaves about this many points on the mesh
    min_coarse_voxel: 0.003       # m, smallest coarse voxel
    fine_points: 1500             # the fine level (last ICP stage, fit quality) uses the voxel that leaves about this many points on the mesh
    min_fine_voxel: 0.002         # m, smallest fine voxel
    icp_distance: 0.02            # m, largest correspondence distance, first ICP iteration
    icp_fine_distance: 0.005      # m, correspondence distance of the fine stage
    icp_coarse_iterations: 10     # coarse-level iterations, distance shrinking to icp_fine_distance
    icp_iterations: 6             # fine-level iterations
    icp_tolerance: 2.0e-05          # m, a stage stops when no point moves more than this
    backward_weight: 0.3          # ICP weight of the mesh-to-points term (visible mesh samples to their nearest observed points) against the points-to-mesh term
    visible_min_cos: 0.3          # mesh samples seen more obliquely than this cosine (normal to line of sight) are left out of the mesh-to-points term: depth cameras lose them
    rim_tolerance: 0.003          # m, a visible mesh sample this far (or half the level's spacing) across the normal from its nearest observed point starts to be pulled: the rim a depth camera loses
    occlusion_every: 3            # ICP casts rays for the mesh's self-occlusion every this many iterations
    refine_distance: 0.03         # m, first correspondence distance refining an observed-frame mesh
    max_refine_motion: 0.03       # m, an observed-frame mesh whose surface the refinement moves further (RMS distance of the moved surface to the unmoved one) is reported failed
    inlier_distance: 0.005        # m, an observed point within this of the mesh surface is an inlier
    min_fitness: 0.8              # fail below this fraction of inliers
    max_rmse: 0.003               # m, fail above this RMS inlier distance
    quality_points: 2000          # fitness and rmse are measured on at most this many of the observed points (evenly strided)
    min_points: 30                # fewer observed points is an error
  fragment_distance: 0.01         # m, an object whose observed points lie this close to a larger registered object's mesh ...
  fragment_fraction: 0.8          # ... at least this fraction of them, is a piece of it (a mask segmentation cut off): no twin body, no target (0: off)
  occluded_gap: 0.1               # m, two objects of one colour whose observed points come this close, the line between them hidden behind something nearer the camera, are taken for one object cut in two by it (a hammer's head and handle either side of a drill): one twin body, both meshes (0: off)

grasping:
  sampler: antipodal              # antipodal | centroid; antipodal: friction-cone pairs on the mesh (default); centroid: the paper's perturbations
  antipodal:
    n_candidates: 64              # grasps returned at most
    n_surface_samples: 8192       # surface points drawn (area-weighted); each casts one inward ray
    friction_coefficient: 0.5     # mu: both contact normals within atan(mu) of the closing axis
    ray_spread: 0.5               # inward rays are drawn within this fraction of the friction cone around -normal
    approach_angles: 8            # approach directions per pair, evenly spaced around the pair axis from the most top-down one
    max_tilt: 1.6                 # rad, largest angle between the approach and straight down
    standoff: 0.1                 # m, pre-grasp standoff along -approach; the approach over it must be free
    width_margin: 0.005           # m, widths up to max_width minus this
    min_height_above_table: 0.005 # m, the open fingers' lowest point stays this far above the table
    max_pad_shift: 0.015          # m, the TCP may back off this much along -approach (contacts toward the fingertips, at most finger_depth / 2 plus the fingertips' advance closed to the width, less 2 mm) to keep the open and the closed fingers off the table
    pad_tolerance: 0.004          # m, a closing pad may meet the object this much before its contact
    clearance_scale: 0.02         # m, palm-to-object gap that earns the full clearance term
    w_align: 1.0                  # weight: contact normals' alignment with the closing axis
    w_centre: 1.0                 # weight: closing line's closeness to the mesh centroid
    w_clearance: 0.5              # weight: free space in front of the palm
    w_top: 1.0                    # weight: top-down approach (cosine to straight down)
    nms_distance: 0.005           # m, a candidate this close to a better one ...
    nms_angle: 0.2                # rad, ... and this close in approach and closing axis is dropped
    max_collision_checks: 768     # with the scene check while sampling (run.sample_collision_free), at most this many candidates are checked: fewer grasps rather than seconds of checks where the object is boxed in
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
  validation:
    collision_margin: 0.001       # m, the table, bin and other bodies (and the target, for the arm's approach) are grown by this clearance
    lift_height: 0.1              # m, straight lift after the grasp
    approach_step: 0.01           # m, TCP spacing of the IK'd states along the approach and the lift
    ik_position_tolerance: 0.005  # m, largest FK position residual accepted
    ik_rotation_tolerance_deg: 2.0 # deg, largest FK rotation residual accepted
    ik_iterations: 80             # damped-least-squares iterations from a distant seed (from the previous state: a quarter)
    short_standoff: 0.04          # m, where no IK reaches a grasp's pre-grasp, it is tried this far back along the approach instead (a tilted approach at the edge of the reach: its pre-grasp lies further out than the grasp); 0: never
    ik_restarts: 4                # random seeds tried for the pre-grasp after the home configuration
    max_joint_jump_deg: 30.0      # deg, largest joint change between consecutive approach or lift states
    physics_trials: 24            # physics trials at most per validation, in score order
    physics_stop_after: 10        # stop the trials once this many held (0: no early stop)
    trial_mass_scale: 3.0         # the target's mass (and inertia) is scaled by this during the trial, then clipped to [trial_mass_min, trial_mass_max]: a twin body's density is a guess (500 kg/m^3 by default; household objects span ~200-2500)
    trial_mass_min: 0.3           # kg, the trial's mass is at least this
    trial_mass_max: 0.9           # kg, and at most this (0: no cap)
    trial_friction: 0.0           # the target's lateral friction during the trial, at most its own (0: its own; the calibrated setting: the mass carries the pessimism)
    shake_amplitude: 0.01         # m, radius of the TCP's horizontal circles while shaking
    shake_angle_deg: 8.0          # deg, amplitude of the TCP's twist about the approach axis while shaking
    shake_frequency: 4.0          # Hz, shake frequency: peak acceleration amplitude x (2 pi f)^2 (0.63 g at 1 cm, 4 Hz)
    shake_cycles: 1               # shake periods
    settle_time: 0.05             # s, simulated time held still after the lift and after the shake
    hold_tolerance: 0.02          # m, largest object displacement relative to the TCP that still counts as held
    seed: 0                       # seed of the IK restarts

bodies:
  density: 500.0                  # kg/m^3, uniform density of a twin body (household objects: 400-600; water 1000)
  min_mass: 0.01                  # kg, mass clamp, low end
  max_mass: 3.0                   # kg, mass clamp, high end
  lateral_friction: 0.8           # Coulomb friction coefficient
  spinning_friction: 0.001        # m, torsional friction about the contact normal
  rolling_friction: 0.001         # m, rolling resistance
  visual_face_budget: 2000        # faces, the visual mesh is simplified to at most this
  decomposition: coacd            # coacd | vhacd | hull; convex decomposition backend; falls back coacd -> vhacd -> hull
  decompose_face_budget: 2000     # faces, the mesh handed to the decomposition is simplified to at most this (time grows with it)
  decompose_timeout_s: 3.0        # s, time budget of one decomposition backend before falling back to the next
  coacd_threshold: 0.08           # CoACD concavity threshold: lower keeps more detail with more parts (CoACD default 0.05)
  refine_threshold: 0.03          # CoACD concavity threshold of a body decomposed again because its parts hide a concavity a grasp needs (0: never)
  coacd_max_convex_hull: 12       # parts, CoACD most convex parts after merging (-1: no limit)
  coacd_resolution: 500           # samples, CoACD surface samples for the concavity metric (CoACD default 2000)
  coacd_mcts_iterations: 30       # CoACD tree-search iterations per cut (default 150)
  coacd_mcts_nodes: 10            # CoACD tree-search children per node (default 20)
  coacd_mcts_max_depth: 2         # CoACD tree-search depth (default 3)
  coacd_preprocess_mode: "off"     # off | auto | on; CoACD manifold remeshing; the repaired mesh is closed, so off (auto/on remesh: slower, coarser)
  coacd_preprocess_resolution: 30 # voxels, CoACD remeshing grid when preprocessing
  vhacd_resolution: 50000         # voxels, V-HACD voxel count (fallback backend)
  max_hull_vertices: 64           # vertices, V-HACD most vertices per convex part
  seed: 0                         # seed of CoACD's random search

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
  smooth_time_s: 3.0          # s, shortcut time cap, a safety only: smooth_iterations is the budget (a heavy path's 100 take ~0.12 s on 2 cores, twice that on a slowed host); a cap that cuts them makes the path, and the run, depend on the machine's speed and load (0.5 s did, on a host running 1.5-2x slower)
  collision_margin: 0.005     # m, clearance required to the environment
  velocity_scale: 1.0         # fraction of the robot's joint velocity limits
  acceleration_scale: 1.0     # fraction of the robot's joint acceleration limits
  dt: 0.01                    # s, trajectory sampling period

execution:
  position_gain: 0.3              # PyBullet motor positionGain (Kp) of the arm joints
  velocity_gain: 1.0              # PyBullet motor velocityGain (Kd) of the arm joints
  max_force_scale: 1.0            # motor force limit = URDF joint effort x this
  goal_tolerance_rad: 0.005       # rad, every joint within this of the final set point ends a motion
  settle_velocity: 0.05           # rad/s, and every joint slower than this
  settle_timeout_s: 1.0           # s, longest hold of the final set point after a trajectory
  start_tolerance_rad: 0.05       # rad, a trajectory starting further than this from the arm is refused
  abort_tracking_error_rad: 0.3   # rad, following error that stops a motion (the controller's fault)
  move_speed_scale: 1.0           # move_to, follow_path: fraction of the robot's velocity and acceleration limits
  path_blend_rad: 0.05            # rad, follow_path: corner blend of the dense path's time parameterisation (0: rest at every state)
  contact_force_min: 0.5          # N, a contact counts from this normal force
  touchdown_force: 1.0            # N, a guarded lowering stops once the held object and the hand press on something with this much more force than at its start
  gripper_force: 0.0              # N, force (N m for revolute joints) limit per gripper joint (0: the robot's gripper.force, urdf/robots.yaml)
  gripper_lead_fraction: 0.1      # the gripper set point leads the measured drive by this fraction of the stroke while it runs freely: the speed (1: straight to the target under the force limit)
  squeeze_fraction: 0.5           # and by this once it is slowed by an object: the squeeze
  gripper_timeout_s: 2.0          # s, longest close or open
  gripper_stall_rate: 0.1         # 1/s, the drive counts as stopped below this speed, strokes per second
  gripper_stall_time_s: 0.1       # s, over this window
  holding_fraction: 0.97          # a drive stopped short of this fraction of closed has something between the fingers
  contact_sensing: true           # holding also needs both fingers pushing on one body (finger force sensors); off: the drive alone

run:
  prompt: ""                      # objects to pick (segmentation prompt; empty: all); --prompt overrides
  max_attempts_per_object: 3      # attempts that moved the robot (a grasp tried; a push is not one) on one physical object before it is skipped
  max_dry_attempts: 3             # attempts on one object that fail before the robot moves (no grasp, no plan) while the scene stays as it is; the object is tried again once the robot changed the scene
  max_attempts_per_object_in_all: 8 # attempts of any kind on one physical object before it is skipped
  max_attempts: 0                 # attempts in all (0: max_attempts_per_object_in_all x objects on the table)
  max_frames: 0                   # frames captured at most (0: 2 x max_attempts + 2)
  grasp_candidates: 64            # grasps sampled per attempt
  sample_collision_free: true     # the sampler keeps only grasps whose gripper clears the twin (neighbours, bin, table), checked as it samples; false: the first grasp_candidates by score, checked afterwards
  physics_fallback: true          # where no grasp passes the physics trial, try those that gripped and held best in it (the trial is pessimistic); false: give up
  grasp_options: 3                # valid grasps tried (best first) until the motion to one plans
  approach_speed_scale: 0.5       # approach, lift and retreat at this fraction of the robot's limits
  path_blend_rad: 0.01            # rad, corners of the validated approach and lift paths are blended by at most this (0: rest at every state)
  carry_margin: 0.04              # m, clearance to the scene while carrying (the object may sit in the hand off the grasp the twin assumes: a hammer held by its handle turns 10-25 deg about the fingers, its head 3-8 cm lower)
  place_clearance: 0.06           # m, the carried object's lowest point above the bin's rim (or where it would rest) where the transfer ends; the descent lowers it from there (more than carry_margin)
  place_wall_gap: 0.02            # m, the carried footprint is kept this far inside the bin's walls, so that it can be lowered in (the descent keeps the planning margin to them); where nothing fits so, 5 mm (the descent stops short of the walls and lets it go higher)
  place_planner: heightmap        # where a carried object goes in the bin: heightmap (deepest first, then into a corner, over the twin's height map of the bin) | centre (the middle first, then the sides and corners, over the rim)
  follow_bin_view: true           # with the camera over the bin: the twin's bodies in the bin are lowered to what it sees under them before each attempt, and place_observed's height map is what it sees of the whole bin (false: what the main camera sees of it)
  place_observed: true            # heightmap: where the last frame sees into the bin, the height map is what it sees there rather than the twin's bodies (let go and dropped straight down, they stand higher than what settled); the camera over the bin's frame with follow_bin_view, else the main camera's (about 60 % of the bin)
  place_top_weight: 1.0           # heightmap: m of cost per metre the placed object's top would stand above the rim (the pile later objects come down on)
  place_centre_limit: 0.04        # m, heightmap: a place whose object's centre would rest more than this above the rim is taken only where nothing else fits (out of the bin's volume)
  place_corner_weight: 0.1        # heightmap: m of rest height that one metre of footprint distance from the nearest walls (along x plus along y) costs
  place_room_weight: 0.0          # heightmap: m of cost per m^2 a place takes from the largest free rectangle of the bin's floor (a pocket beside what lies there costs nothing, cutting the free floor in two the most: a hammer coming later keeps its lane); 0: not counted (the default: at 1.0 the six benches came out as without it)
  place_from_back: true           # heightmap: the corners counted are those of the bin's long wall away from the robot (the bin fills from its back); false: any corner
  topple_above: 0.03              # m, heightmap: an object that would stand more than this above the bin's rim is also offered pushed over after its release (put down standing, pushed at the fingers along the closing axis, it tips over and lies); 0: never
  place_cell: 0.015               # m, heightmap: cell size of the bin's height map
  max_extra_lift: 0.15            # m, when the lifted object still meets something in the twin, it is lifted up to this much higher (in two tries) before the transfer
  release_height: 0.015           # m, the hand lowers the object into the bin until its lowest point is this far above the floor (or the walls stop it)
  release_rise: 0.08              # m, after the release the hand rises straight up this far before it turns home
  place_yaws: 8                   # hand turns about the vertical tried over the bin (per half turn)
  match_distance: 0.05            # m, a newly perceived object within this (horizontally) of an earlier one is the same object
  change_threshold: 0.015         # m, a depth change above this is a change of the scene
  change_min_pixels: 150          # px, a connected change this large (outside the placed object) means the scene changed: perceive again
  reuse_tolerance: 0.005          # m, perceiving again, an object whose mesh bounds lie within this of an earlier object's keeps that twin body
  carry_speed_scale: 0.5          # the transfer, carrying the object, at this fraction of the planning speed limits (hard accelerations shake objects loose)
  bin_seen_above_rim: 0.08       # m, the middle the camera over the bin sees of an arrived object may lie this far over the rim and it is in the bin (the truth counts its URDF origin up to 5 cm over it; the seen middle lies higher: the dev set's drill and chips can have their origins at their bottoms)
  bin_seen_fraction: 0.4          # with the camera over the bin (camera.bin_camera): after an attempt, an object is in the bin when that camera saw this fraction of its smallest silhouette (the registered mesh seen along its oriented box's axes) arrive there in its colours, in parts reaching inside the walls, their middle inside the bin (within its walls, at most run.bin_seen_above_rim over its rim): a claimed placement it does not show is revised, a drop on the way it shows is claimed placed (0: only the main camera judges)
  bin_hidden_fraction: 0.1        # a claimed placement the camera over the bin does not show (fewer than run.bin_seen_fraction) is in the bin after all, hidden under or behind what lies there, when that camera saw this fraction of its smallest silhouette arrive in its colours, their middle within the walls and below the rim, and the next perception does not see it on the table (0: never)
  bin_drop_pixels: 1500           # px, after a drop during the transfer, an object no longer seen on the table while the camera's part of the bin changed this much fell into the bin: claimed placed (0: never)
  fell_out_tolerance: 0.3         # after a claimed placement, an object newly seen on the table with the placed one's colour and its sorted oriented-box extents within this fraction of the placed one's is that object, not in the bin: the claim is revised
  blocked_overlap: 0.01           # m, an object is blocked when another body's bottom lies above its top less this, their footprints overlapping
  push_distance: 0.08            # m, where no grasp on an object is valid (out of reach, boxed in by a wall or neighbours), the closed hand pushes (or drags) it this far toward the workspace's middle, up to run.max_pushes times per object, and it is tried again (0: never)
  big_first_by: volume          # what biggest means for big_first_gap: volume: the bounding box's; footprint: its two largest extents' product (the area it covers lying flat)
  big_first_gap: 0.03            # m, targets clear of every neighbour by at least this are taken biggest first (bounding box volume: they fill the bin's floor before the small ones), before the rest, most free-standing first (0: all most free-standing first)
  long_first: true               # of the targets clear of every neighbour by run.big_first_gap, one whose footprint is longer than the bin is wide (less run.place_wall_gap at each wall) fits in it only along its length: it is taken before the biggest, before they break up that length (false: the biggest first)
  drop_mass_factor: 3.0          # after an object fell from the hand (lift or transfer), the twin's guess of its mass is raised by this for its next attempts: their physics trial asks for a firmer hold (1: never)
  drag_press: 0.01               # m, where the hand cannot push an object from behind (out of reach, a neighbour there), it presses its closed fingertips this far into the object's top and drags it instead (0: never)
  max_pushes: 3                  # pushes (or drags) per object at most: one may not bring it far enough
  push_min_offset: 0.1           # m, objects whose centre lies nearer the workspace's middle than this are not pushed
  perception_workers: 0           # processes that perceive a frame's objects side by side (depth, generation, registration; the same results): 0: one per CPU core, at most 4; 1: in the runner's process. Model backends (depth_anything_v2, hunyuan3d) always run in the runner's process

sandbox:
  image_width: 800                # px, grasps.png width
  image_height: 600               # px, grasps.png height
  fov_deg: 40.0                   # deg, vertical field of view of the virtual camera
  view_margin: 0.01               # m, space kept around the bounding sphere of the object and the drawn grasps
  draw_valid: 5                   # best valid grasps drawn (green, numbered)
  draw_invalid: 4                 # best-scoring rejected grasps (a check failed) drawn (red, thin)

session:
  out_root: sessions          # folder for timestamped sessions when --out is not given
