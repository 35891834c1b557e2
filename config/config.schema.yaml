$schema: "https://json-schema.org/draft/2020-12/schema"
description: jointmap workflow configuration (config/config.yaml)
type: object
additionalProperties: false
properties:
  sites:
    type: string
    minLength: 1
    default: config/sites.tsv
    description: site table (TSV); relative paths in it resolve against its folder
  results:
    type: string
    minLength: 1
    default: results
    description: output folder for results/{site}/
  logs:
    type: string
    minLength: 1
    default: logs
    description: folder for per-rule logs
  benchmarks:
    type: string
    minLength: 1
    default: benchmarks
    description: folder for Snakemake benchmark tables
  seed:
    type: integer
    minimum: 0
    maximum: 4294967295
    default: 0
    description: seed for randomised steps
  ingest:
    type: object
    additionalProperties: false
    default: {}
    properties:
      outlier_k:
        type: integer
        minimum: 2
        maximum: 256
        default: 16
        description: neighbours for the statistical outlier test
      outlier_std_ratio:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 3.0
        description: standard deviations above the mean kNN distance that flag a point
      outlier_keep_surface:
        type: boolean
        default: true
        description: keep points above the threshold that lie on the surface of their neighbours
  sfm:
    type: object
    additionalProperties: false
    default: {}
    properties:
      camera_model:
        type: string
        enum: [SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV]
        default: SIMPLE_RADIAL
        description: COLMAP camera model
      matcher:
        type: string
        enum: [auto, exhaustive, sequential, spatial]
        default: auto
        description: feature matching strategy
      max_image_size:
        type: integer
        minimum: 64
        maximum: 20000
        default: 3200
        description: longest image side for feature extraction (px)
      max_num_features:
        type: integer
        minimum: 100
        maximum: 100000
        default: 8192
        description: SIFT features per image
      min_registered_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.5
        description: share of registered images below which the result is degraded
  register:
    type: object
    additionalProperties: false
    default: {}
    properties:
      gnss_sigma_m:
        type: number
        exclusiveMinimum: 0
        maximum: 1000
        default: 3.0
        description: camera-centre noise (m)
      icp_starts:
        type: integer
        minimum: 1
        maximum: 1000
        default: 32
        description: ICP multi-start count
      method:
        type: string
        enum: [auto, gnss, global]
        default: auto
        description: initial alignment (gnss positions, or global geometric registration)
      icp_levels:
        type: integer
        minimum: 2
        maximum: 6
        default: 3
        description: coarse-to-fine ICP levels
      icp_coarse_voxel_residuals:
        type: number
        exclusiveMinimum: 0
        maximum: 10
        default: 0.5
        description: coarsest ICP voxel / initial-alignment residual
      icp_fine_voxel_spacings:
        type: number
        minimum: 1
        maximum: 50
        default: 3.0
        description: finest thinned ICP voxel / TLS median spacing
      icp_max_dist_residuals:
        type: number
        minimum: 1
        maximum: 20
        default: 3.0
        description: initial correspondence distance / initial-alignment residual
      global_min_fitness:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.6
        description: global registration share of SfM points on the TLS surface
      global_min_overlap:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.75
        description: global registration share of the SfM height-map cells a placement must find TLS points in
      min_inlier_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.3
        description: ICP inlier share below which the result is degraded
      min_share_below_half_spacing:
        type: number
        minimum: 0
        maximum: 1
        default: 0.6
        description: share of the ICP inlier residuals under half of max(TLS spacing, GSD) for a trusted result
      icp_min_track_length:
        type: integer
        minimum: 2
        maximum: 100
        default: 3
        description: SfM points used by the ICP are seen in at least this many images
      icp_max_error_px:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 1.0
        description: ICP points' reprojection error bound (px; at least 3 x the median)
      icp_min_tri_angle_deg:
        type: number
        minimum: 0
        maximum: 90
        default: 2.0
        description: ICP points' smallest triangulation angle (deg)
      icp_min_points:
        type: integer
        minimum: 10
        maximum: 1000000
        default: 300
        description: fewer selected ICP points than this relaxes the selection
      icp_scale_search:
        type: number
        minimum: 0
        maximum: 0.5
        default: 0.08
        description: relative half-range of the full-resolution ICP scale search (0 = off)
  detect:
    type: object
    additionalProperties: false
    default: {}
    properties:
      weights:
        type: [string, "null"]
        minLength: 1
        default: null
        description: detector weights (.pt); null = shipped weights / labels mode
      img_size_px:
        type: integer
        minimum: 32
        maximum: 4096
        multipleOf: 32
        default: 640
        description: model input size (px)
      conf_thres:
        type: number
        minimum: 0
        maximum: 1
        default: 0.25
        description: score threshold
      iou_thres:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.5
        description: NMS IoU threshold
      max_det:
        type: integer
        minimum: 1
        maximum: 100000
        default: 300
        description: most boxes per tile / image
      tile:
        type: string
        enum: [auto, always, never]
        default: auto
        description: tiled inference of large frames
      tile_size_px:
        type: integer
        minimum: 32
        maximum: 16384
        default: 640
        description: tile edge (original px)
      tile_overlap:
        type: number
        minimum: 0
        exclusiveMaximum: 0.9
        default: 0.2
        description: tile overlap share
      tile_min_side_px:
        type: integer
        minimum: 32
        default: 1280
        description: tile=auto threshold on the longer side (px)
      full_frame:
        type: boolean
        default: true
        description: downscaled whole-frame pass when tiling
      merge_iou:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.5
        description: IoU (common view) that merges boxes of two tiles
      edge_px:
        type: number
        minimum: 0
        default: 4.0
        description: distance from an inner tile border that marks a cut box side (model px)
      batch_size:
        type: integer
        minimum: 1
        maximum: 1024
        default: 4
        description: inputs per forward pass
      dataset:
        type: [string, "null"]
        minLength: 1
        default: null
        description: data.yaml for train_detector / evaluate_detector
      train:
        type: object
        additionalProperties: false
        default: {}
        properties:
          model:
            type: string
            enum: [nano, small]
            default: nano
            description: width/depth scale
          eca:
            type: boolean
            default: true
            description: ECA attention
          bifpn:
            type: boolean
            default: true
            description: BiFPN neck
          box_loss:
            type: string
            enum: [siou, ciou]
            default: siou
            description: box regression loss
          epochs:
            type: integer
            minimum: 1
            maximum: 100000
            default: 100
            description: training epochs
          batch:
            type: integer
            minimum: 1
            maximum: 4096
            default: 16
            description: batch size
          lr:
            type: number
            exclusiveMinimum: 0
            maximum: 1
            default: 0.001
            description: peak learning rate
          img_size_px:
            type: integer
            minimum: 32
            maximum: 4096
            multipleOf: 32
            default: 640
            description: training image size (px)
          mosaic:
            type: number
            minimum: 0
            maximum: 1
            default: 0.5
            description: mosaic probability
          close_mosaic:
            type: integer
            minimum: 0
            default: 5
            description: last epochs without mosaic
          device:
            type: string
            minLength: 1
            default: auto
            description: training device (auto, cpu, cuda, cuda:N)
          time_limit_s:
            type: [number, "null"]
            exclusiveMinimum: 0
            default: null
            description: training time limit (s)
      evaluate:
        type: object
        additionalProperties: false
        default: {}
        properties:
          img_size_px:
            type: integer
            minimum: 32
            maximum: 4096
            multipleOf: 32
            default: 640
            description: evaluation input size (px)
          conf_thres:
            type: number
            minimum: 0
            maximum: 1
            default: 0.001
            description: evaluation score threshold
          iou_thres:
            type: number
            exclusiveMinimum: 0
            maximum: 1
            default: 0.6
            description: evaluation NMS IoU
          max_det:
            type: integer
            minimum: 1
            maximum: 100000
            default: 300
            description: detections per image counted

  roi:
    type: object
    additionalProperties: false
    default: {}
    properties:
      margin_frac:
        type: number
        minimum: 0
        maximum: 1
        default: 0.05
        description: box growth (share of its size)
      min_points:
        type: integer
        minimum: 1
        maximum: 100000000
        default: 50
        description: smallest ROI
      merge_overlap:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.5
        description: overlap share that merges two candidate ROIs
      min_view_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.0
        description: a point stays in an ROI when this share of the cameras that see it box it (0 = union of the views)
      unseen_roi:
        type: boolean
        default: true
        description: the points no registered camera sees form one more ROI (false = only the boxes)
      min_boxed_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.3
        description: boxes holding less than this share of the points the cameras see -> unguided fallback, flagged (0 = off; needs unseen_roi)
  segment:
    type: object
    additionalProperties: false
    default: {}
    properties:
      voxel_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 50
        default: 2.0
        description: working voxel edge / median spacing
      max_working_points:
        type: integer
        minimum: 10000
        maximum: 100000000
        default: 800000
        description: largest working set
      normal_radius_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 6.0
        description: PCA radius / median spacing
      normal_shift_share:
        type: number
        minimum: 0
        maximum: 1
        default: 0.5
        description: share of the k nearest neighbours whose neighbourhood a non-planar point may take (0 = off)
      curvature_max:
        type: number
        exclusiveMinimum: 0
        maximum: 0.33
        default: 0.02
        description: planarity threshold (change of curvature)
      kde_cone_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 45
        default: 4.0
        description: pole density cone (deg)
      peak_separation_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 12.0
        description: merge set peaks closer than this (deg)
      min_set_share:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.02
        description: smallest share of planar points per set
      assign_max_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 20.0
        description: largest normal-to-set angle (deg)
      max_sets:
        type: integer
        minimum: 1
        maximum: 100
        default: 12
        description: most sets
      unset_planes:
        type: boolean
        default: true
        description: planes from unset planar points
      edge_angle_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 10.0
        description: largest neighbour normal angle (deg)
      connect_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 50
        default: 2.5
        description: longest graph edge / voxel
      ransac_distance_m:
        type: [number, "null"]
        exclusiveMinimum: 0
        maximum: 10
        default: null
        description: MSAC inlier distance (m), null = adaptive
      ransac_trials:
        type: integer
        minimum: 1
        maximum: 100000
        default: 200
        description: MSAC hypotheses
      band_sigma:
        type: number
        exclusiveMinimum: 0
        maximum: 20
        default: 3.0
        description: membership band in robust sigmas
      band_max_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 1000
        default: 10.0
        description: band upper bound / spacing
      merge_angle_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 45
        default: 8.0
        description: merge angle (deg)
      curved_merge_max_deg:
        type: number
        minimum: 0
        maximum: 45
        default: 20.0
        description: largest angle (deg) between touching pieces of one curved joint merged (0 = off)
      split_at_crossings:
        type: boolean
        default: true
        description: split planes into the exposures that points of other surfaces separate
      split_disconnected:
        type: boolean
        default: true
        description: split each plane's final points into connected exposures (one plane = one exposure)
      split_normal_max_deg:
        type: number
        minimum: 0
        maximum: 90
        default: 30.0
        description: in the split into exposures, points whose normal is farther than this (deg) from their plane's link only to agreeing ones, so foreign points cannot chain coplanar exposures (0 = off)
      roi_grow:
        type: boolean
        default: true
        description: guided runs grow the planes found in the ROIs into the points outside them
      merge_distance_m:
        type: [number, "null"]
        exclusiveMinimum: 0
        maximum: 100
        default: null
        description: coplanarity tolerance (m), null = adaptive
      min_plane_points:
        type: integer
        minimum: 3
        maximum: 100000000
        default: 200
        description: smallest plane
      plane_max_relief_ratio:
        type: number
        minimum: 0
        maximum: 1
        default: 0.015
        description: largest noise-corrected relief / extent of a plane (0 keeps all)
      plane_max_scatter_ratio:
        type: number
        minimum: 0
        maximum: 1000
        default: 6.0
        description: largest scatter within a plane / the planes' median (0 keeps all)
      plane_max_local_relief_ratio:
        type: number
        minimum: 0
        maximum: 1000
        default: 3.0
        description: largest relief about local planes / the planes' median (0 keeps all)
      local_relief_window_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 10000
        default: 6.0
        description: edge of the local-relief windows / working spacing
      min_points:
        type: integer
        minimum: 3
        maximum: 100000000
        default: 500
        description: smallest cloud
      roughness_step_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 2.0
        description: Z2 step / spacing
      roughness_window_m:
        type: number
        exclusiveMinimum: 0
        maximum: 10
        default: 0.1
        description: roughness window (m)
      plane_normal_max_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 10.0
        description: normal agreement for a plane's band (deg)
      plane_normal_scatter_factor:
        type: number
        minimum: 0
        maximum: 100
        default: 2.6
        description: widen the normal agreement to this x the plane's median inlier normal angle (0 off)
      plane_normal_adaptive_max_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 25.0
        description: cap of the widened normal agreement (deg)
      plane_kde_cone_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 45
        default: 9.0
        description: plane-pole density cone (deg)
      plane_peak_separation_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 20.0
        description: plane-pole peak separation (deg)
      plane_min_set_share:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.04
        description: smallest weighted share of planes per set
      plane_pole_weight:
        type: string
        enum: [uniform, sqrt]
        default: uniform
        description: weight of each plane pole in set detection
      plane_min_peak_share:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.02
        description: share of poles in a density cone that seeds a set
      plane_min_set_planes:
        type: integer
        minimum: 1
        maximum: 100000
        default: 3
        description: fewest planes per set
      plane_assign_max_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 30.0
        description: largest plane-to-set angle (deg)
      plane_set_mixture:
        type: boolean
        default: true
        description: sets from a Fisher mixture that merges density modes (BIC)
      plane_set_kappa_max:
        type: number
        exclusiveMinimum: 0
        default: 60.0
        description: largest Fisher kappa of a set in the mixture
      plane_set_background_min:
        type: number
        minimum: 0
        maximum: 1
        default: 0.01
        description: smallest random-joint share in the mixture
      plane_set_background_max:
        type: number
        minimum: 0
        maximum: 1
        default: 0.05
        description: largest random-joint share in the mixture
      set_windows:
        type: [array, object, "null"]
        default: null
        description: >-
          user-drawn set windows replacing the automatic sets: one list for every site, or
          site name -> list (null = automatic)
        items:
          $ref: "#/$defs/set_window"
        additionalProperties:
          type: [array, "null"]
          items:
            $ref: "#/$defs/set_window"
      max_planes_per_exposure:
        type: integer
        minimum: 1
        maximum: 100000000
        default: 10000
        description: most planes per exposure
      part_connect_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 2.5
        description: plane piece connection distance / spacing
      ground_max_dip_deg:
        type: number
        minimum: 0
        maximum: 90
        default: 5.0
        description: ground plane dip limit (deg)
      ground_band_m:
        type: number
        minimum: 0
        maximum: 1000
        default: 0.5
        description: ground height band (m)
      roughness_max_step_m:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.005
        description: largest profile step for JRC (m)
      roughness_min_snr:
        type: number
        minimum: 0
        maximum: 1000
        default: 1.5
        description: Z2 signal / noise-correction ratio below which JRC is not measured
      roughness_hurst:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.7
        description: Hurst exponent for the Z2 scale correction
      area_cell_spacings:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 2.5
        description: area raster cell / spacing
      aperture_max_m:
        type: number
        exclusiveMinimum: 0
        maximum: 10
        default: 0.03
        description: largest aperture (m)
      aperture_angle_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 45
        default: 3.0
        description: wall parallelism (deg)
      tile_max_points:
        type: integer
        minimum: 0
        maximum: 100000000000
        default: 20000000
        description: clouds with more points are segmented in tiles (0 never)
      tile_points:
        type: integer
        minimum: 1000
        maximum: 1000000000
        default: 5000000
        description: points per tile core for the automatic tile edge
      tile_size_m:
        type: [number, "null"]
        exclusiveMinimum: 0
        maximum: 100000
        default: null
        description: tile edge in plan (m), null = from tile_points
      tile_overlap_m:
        type: [number, "null"]
        minimum: 0
        maximum: 10000
        default: null
        description: tile margin beyond its core (m), null = automatic
  analyse:
    type: object
    additionalProperties: false
    default: {}
    properties:
      lateral_limit_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        default: 20.0
        description: kinematic lateral limit (deg)
      wedge_height_m:
        type: [number, "null"]
        exclusiveMinimum: 0
        maximum: 10000
        default: null
        description: slope height (m), null = cloud z range
      cohesion_kpa:
        type: number
        minimum: 0
        maximum: 100000
        default: 0.0
        description: joint cohesion (kPa)
      unit_weight_kn_m3:
        type: number
        exclusiveMinimum: 0
        maximum: 100
        default: 26.0
        description: rock unit weight (kN/m3)
      water:
        type: boolean
        default: false
        description: saturated wedge case
      wedge_critical_only:
        type: boolean
        default: false
        description: keep only kinematically critical set pairs in wedges.parquet
  export:
    type: object
    additionalProperties: false
    default: {}
    properties:
      ply_max_points:
        type: integer
        minimum: 1
        default: 5000000
        description: most points in planes.ply
      udec_dialect:
        type: string
        enum: [udec6, udec7]
        default: udec6
        description: UDEC command syntax
      local_origin:
        type: boolean
        default: true
        description: shift Itasca coordinates to a local origin
      udec_section_azimuth_deg:
        type: [number, "null"]
        minimum: 0
        exclusiveMaximum: 360
        default: null
        description: UDEC section azimuth (deg), null = slope dip direction
      per_plane_3dec:
        type: boolean
        default: false
        description: also per-plane 3DEC cuts
  evaluate:
    type: object
    additionalProperties: false
    default: {}
    properties:
      min_iou:
        type: number
        exclusiveMinimum: 0
        maximum: 1
        default: 0.5
        description: matching IoU threshold
      min_points:
        type: integer
        minimum: 1
        maximum: 100000000
        default: 200
        description: smallest counted facet/plane
required: [sites, results]
$defs:
  set_window:
    type: object
    additionalProperties: false
    required: [dip, dip_direction, cone_deg]
    properties:
      dip:
        type: number
        minimum: 0
        maximum: 90
        description: window centre, plane dip (deg)
      dip_direction:
        type: number
        minimum: 0
        exclusiveMaximum: 360
        description: window centre, plane dip direction (deg)
      cone_deg:
        type: number
        exclusiveMinimum: 0
        maximum: 90
        description: window half-angle about its centre (deg)
