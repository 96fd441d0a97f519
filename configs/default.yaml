# torchtrack defaults: every constant of the method, with its docs/method.md section.
# Override with `--config FILE.yaml` (same layout, any subset) or `--set key=value`.
# Numbers may be written in e-notation (1e-3); integer keys have upper bounds (see torchtrack/config.py).

device: cpu            # cpu | cuda | auto

model:                 # docs/method.md section 4.2, person model (metres)
  head_w: 0.16
  head_h: 0.24
  head_d: 0.20
  neck: 0.04
  torso_w: 0.22        # distance between the two cylinder axes
  torso_h: 0.56
  r: 0.11              # radius of the side cylinders
  shoulder_dy: 0.04    # shoulder line below the torso top
  stature: 1.70        # head-top height above the floor of the person these dimensions describe

state:                 # docs/method.md section 4.3
  free: [ry, tx, ty, tz]   # free pose components; their rates are free too

ekf:                   # docs/method.md sections 6 and 10, (9)-(13)
  acc_rot: 0.01        # rad/frame^2
  acc_trans: 0.01      # m/frame^2
  acc_trans_unobserved: 0.003  # m/frame^2, after a frame without observation (first = acc_trans)
  acc_rot_unobserved: 0.005  # rad/frame^2, after a frame without observation (first = acc_rot)
  vertical_rate_decay: 1.0  # t_y's rate x this per prediction (1: constant velocity, as first written)
  vertical_rate_decay_unobserved: 0.65  # the same after a frame without observation (first 1: as above)
  height_return_unobserved: 0.5  # after height_return_after frames without observation, t_y keeps this share
  height_return_after: 2         #   of its offset from the mean height per prediction (1: off, as first written)
  height_mean_weight: 0.1        # the mean height: exponential average of t_y over observed frames
  obs_stride: 2        # every n-th pixel in x and y
  use_shape: true      # W_s and p_B in (11)
  gate_sigma: 3.0      # validation gate, innovation stds (0: off)
  gate_passes: 2       # [choice] 2: the gate again at the posterior, the update redone (docs/method.md section 10; 1: the gate of the prediction alone)
  facing_std: 6.0      # [choice] deg; the walking direction observes r_y (0: off, the paper's (11))
  facing_speed: 0.012  # m/frame; slower hypotheses are not observed by their walking direction
  facing_inflate: 0.0  # [choice] innovation stds; a walking direction further off widens r_y's variance to this (0: off)
  facing_inflate_speed: 0.0  # m/frame; only hypotheses walking faster are widened (0: any)
  facing_inflate_reported: false  # widen only the reported candidate's (false: every candidate's)
  turn_velocity: false # [choice] the predicted velocity turns with the turn rate of r_y (false: (9))
  pixel_heading_std: 15.0  # [choice] deg; the pixels of (11) share a one-frame offset of r_y (0: off, the paper's (11))
  pixel_turn_std: 1.0  # [choice] deg/frame; the same for the rate of r_y (0: off)
  pixel_velocity_std: 0.0  # [choice] m/frame; the same for the horizontal velocity (0: off)
  pixel_offset_speed: 0.0  # m/frame; > 0: the pixels' offsets' stds scale with the hypothesis' speed over this, up to 1 (0: full at any speed)
  consistency_max: 0.8 # occluded: pixel observations with a mean r^2/(HXH^T+W) above this: no update (0: off)
  consistency_behind: true # the consistency test only behind an occluder (false: any occluded hypothesis)

matching:              # docs/method.md section 5, (16)-(18)
  sad_window: 7
  d_max: 128           # at reference_width
  flow_radius: 10      # at reference_width
  reference_width: 320
  scale_with_width: true
  subpixel: true
  disparity_subpixel: equiangular  # parabola (first choice) | equiangular: V fit, less pixel-locking,
                                   #   docs/notes/2026-12-13-rotate-depth-bias.md
  c_v: 2.0             # (16), tuned (docs/matching.md)
  c_d: 0.5             # (17), tuned (docs/matching.md)
  k_v: 50.0            # (18)
  k_d: 50.0            # (18)
  var_min: 0.08333333333333333   # 1/12 px^2
  c_sad: 20.0          # per window pixel
  c_corner: 5.0        # Shi-Tomasi, 0..255 images, tuned
  uniqueness: 0.3      # tuned (docs/matching.md)
  chunk: 16            # displacements per cost-volume chunk
  tile_rows: 39        # the search runs on tiles of 39 x 64 pixel centres (240 rows: 6 tiles),
  tile_cols: 64        #   tile_batch of them at a time (cache-sized working set)
  flow_tile_rows: 24   # flow's tiles: smaller, since its costs per centre are 3.4 x the disparity's and
  flow_tile_cols: 36   #   the tracker's regions of interest are person-sized (less of a tile wasted)
  tile_batch: 32
  prefilter_cap: 31.0  # disparity SAD on the x-derivative clipped to +-31 (0: raw images)
  compile: false       # torch.compile the per-chunk search (slow first call, faster after)

region:                # docs/method.md section 8, (3)-(8)
  prior: cubature      # cubature | mc
  cubature_w0: 0.2
  mc_samples: 64
  uniform_flow: 10.0   # px/frame at reference_width
  uniform_disp: 130.0  # px at reference_width
  t_T: 0.5
  cues: both           # both | flow | disparity
  partial: prior       # prior | marginal: pixels with some invalid components
  prior_max: 0.9       # cap on the prior (1: none, as first written): observations can take a pixel out of S_t
  obs_var_scale: 0.05  # W_i of the likelihood (5): max(scale x (18), var_min), first 1; the EKF keeps (18)
  model_depth_std: 0.0 # [choice] m; the model's surface this far from a real body's, in the likelihood's disparity variance (0: off)
  window_fill: 0.6     # hypotheses share a window size while their boxes fill this share of it (0: one size)

shape:                 # docs/method.md section 9
  n_shoulder_rows: 5
  gap: 2
  var_floor: 4.0        # px^2; first 0.25, raised: see docs/notes/2026-12-13-shape-var-floor.md
  n_top: 3
  occl_ratio: 0.8          # first 0.5, on the observed basis (docs/notes/2026-12-13-occlusion.md)
  occl_front_ratio: 0.3    # first 0.3; more in front: behind an occluder
  occl_sigma: 3.0
  occl_predict_ratio: 0.2  # occluded, not behind an occluder, more in front: prediction only (1: never)
  occl_min_seen: 0.2       # behind an occluder with less of the silhouette seen: prediction only (0: never)
  merge_ratio: 1.3

candidates:            # docs/method.md section 11, (14)-(15)
  vicinity_deg: 10.0
  elim_frames: 5
  elim_ratio: 1.5
  max_candidates: 8
  facing_speed: 0.01   # m/frame; a candidate walking backwards is dropped (0: off)
  walk_smoothing: 0.2  # weight of this frame's velocity in the smoothed walking direction (0: report by criterion only)
  facing_position: 0.1 # m; candidates this close to the best: report the one facing the walking direction
  facing_ratio: 0.0    # mean criterion ratio to the best for the facing tie-break (0: every alive one within facing_position)
  observed_share: 0.25 # fewer observations than this share of the target's best-observed candidate: not observed
  unexplained_cost: 4.0    # [choice] (15) over the best-observed rival's observations: each lacking one costs this x its criterion (0: off)
  unexplained_heading: 15.0 # deg; candidates this close in heading are rivals
  max_spread: 1.0      # [choice] m; a candidate further than this from the last report is removed (0: off)
  realign_deg: 0.0     # deg; a candidate this far from its smoothed walking direction is set onto it (0: off)
  realign_speed: 0.02  # m/frame; slower candidates are not realigned
  keep_reported: true  # no candidate observed this frame (or none over elim_frames): keep the reported one
  heading_doubt: 45.0  # [choice] deg; reported heading this far from its walking direction ...
  heading_doubt_frames: 3  # ... for this many frames in a row: declared lost (0: off)
  lost_after: 50       # frames in a row without an observation of the reported candidate: the target is lost (batch_track)

init:                  # docs/method.md section 12
  init_flow: 1.0
  init_disp: 3.0
  std_rot: 0.2
  std_trans: 0.1
  std_rate_rot: 0.05
  std_rate_trans: 0.05
  min_pixels: 20       # fewer moving pixels: no motion
  depth_estimate: mode # mode | median | mean (Z_m of S_v)
  ry_samples: 360      # r_y grid for W_s(r_y) = W_s
  extrema: true        # [choice] also a candidate at each extremum of W_s(r_y) in the free slots
  extrema_gap: 20.0    # deg; an extremum this close to a solution adds none
  body_size: true      # scale the model to the person: first-frame head-top height / model.stature
  head_exponent: 1.0   # the head's height scales as the size to this power (0.5: heads vary less than bodies; 1: uniform)
  stature_min: 0.9     # m; the measured head-top height is clamped to [stature_min, stature_max]
  stature_max: 2.3

detect:                # init: detect (torchtrack.detection; not in the paper, docs/shape_and_init.md)
  frames: 3            # the first frames HOG searches for upright persons
  min_height: 0.2      # smallest person found, share of the image height (sets HOG's upscaling: 2x at 240 rows)
  hit_threshold: -0.75 # HOG's SVM margin for a proposal (low: the stereo check is the stricter test)
  floor_clearance: 0.1 # m; points lower above the floor are floor
  depth_tol: 0.4       # m; the person: within this of the proposal's dominant depth, connected to its torso
  lowest_max: 0.5      # the lowest point seen is at most this share of the head-top height above the floor
  width_min: 0.2       # m
  width_max: 1.2       # m
  width_share_max: 0.7 # widest person as a share of its head-top height
