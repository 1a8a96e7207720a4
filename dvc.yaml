# The ablation pipeline. Params come from params.yaml (composed from conf/ by Hydra).
# Per-variant stages (pair/match/.../road/evaluate) run for every entry of `variants`.
#
# Each stage declares the files and the params it reads; its cached outputs hold no
# wall times, so a re-run with the same inputs gives byte-identical outputs and stops
# there. Wall times go to timings/<stage>.json, an uncached metric of each stage that no
# stage depends on (evaluate reads them for the Time column: see drivesfm/timing.py).
# Every stage also validates the whole params.yaml before it works (drivesfm/params.py);
# that check changes no output, so it is not a declared param.
stages:
  # One per local file or folder the run reads (params.yaml's `inputs`, computed when conf/ is
  # composed; none for the synthetic dataset): DVC tracks the path itself, the stage writes
  # the SHA-256 of the files the selection reads to data/inputs/<name>.json.
  input:
    foreach: ${inputs}
    do:
      cmd: python -m stages.input ${key}
      deps:
        - stages/input.py
        - drivesfm/inputs.py
        - drivesfm/datasets
        - ${item}
      params:
        - inputs.${key}
        - dataset
      outs:
        - data/inputs/${key}.json
      metrics:
        - timings/input@${key}.json:
            cache: false

  download:
    cmd: python -m stages.download
    deps:
      - stages/download.py
      - drivesfm/datasets
      - drivesfm/calibration.py
      - drivesfm/sequence.py
      - drivesfm/inputs.py
      - data/inputs
    params:
      - dataset
    outs:
      - data/sequence
    metrics:
      - timings/download.json:
          cache: false

  # Which network `segment` runs: fetched into the user cache and converted on first use,
  # its sha256 recorded. Cheap; re-run when a variant changes, it gives the same record
  # unless the masks are needed or not needed any more, so `segment` stays up to date.
  segment_model:
    cmd: python -m stages.segment_model
    deps:
      - stages/segment_model.py
      - drivesfm/inputs.py
      - data/inputs
      - drivesfm/segmentation
      - drivesfm/cityscapes.py
      - drivesfm/datasets/download.py
    params:
      - segment.backend
      - segment.network
      - segment.onnx
      - variants
    outs:
      - data/segment_model.json
    metrics:
      - timings/segment_model.json:
          cache: false

  segment:
    cmd: python -m stages.segment
    deps:
      - stages/segment.py
      - drivesfm/segmentation
      - drivesfm/cityscapes.py
      - data/sequence
      - data/segment_model.json
    params:  # all of `segment` but `segment.moving` (read by moving_keypoints)
      - segment.backend
      - segment.classes
      - segment.dilation
      - segment.threshold
      - segment.temporal
      - segment.onnx
    outs:
      - data/masks
    metrics:
      - timings/segment.json:
          cache: false

  extract:
    cmd: python -m stages.extract
    deps:
      - stages/extract.py
      - drivesfm/features.py
      - data/sequence
    params:
      - features
    outs:
      - features/all
    metrics:
      - timings/extract.json:
          cache: false

  mask_keypoints:
    cmd: python -m stages.mask_keypoints
    deps:
      - stages/mask_keypoints.py
      - drivesfm/features.py
      - data/sequence/frames.txt
      - features/all
      - data/masks
    outs:
      - features/static
    metrics:
      - timings/mask_keypoints.json:
          cache: false

  moving_keypoints:
    cmd: python -m stages.moving_keypoints
    deps:
      - stages/moving_keypoints.py
      - drivesfm/segmentation/moving.py
      - drivesfm/cityscapes.py
      - drivesfm/features.py
      - drivesfm/matching.py
      - data/sequence/frames.txt
      - data/sequence/camera.json
      - features/all
      - data/masks
    params:
      - segment.moving
      - matching
      - seed
      - keypoint_sets  # whether a variant uses the policy (none: nothing is classified)
    outs:
      - features/moving
    metrics:
      - timings/moving_keypoints.json:
          cache: false

  pair:
    foreach: ${variants}
    do:
      cmd: python -m stages.pair ${key}
      deps:
        - stages/pair.py
        - drivesfm/pairs
        - data/sequence/frames.txt
      params:
        - variants.${key}.pairs.method
        - variants.${key}.pairs.k
      outs:
        - pairs/${key}
      metrics:
        - timings/pair@${key}.json:
            cache: false

  match:
    foreach: ${variants}
    do:
      cmd: python -m stages.match ${key}
      deps:
        - stages/match.py
        - drivesfm/matching.py
        - drivesfm/pairs
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - features/${item.keypoints}
        - pairs/${key}
      params:
        - matching
        - seed
        - variants.${key}.keypoints
        - variants.${key}.pairs
      outs:
        - matches/${key}
      metrics:
        - timings/match@${key}.json:
            cache: false

  refine_keypoints:
    foreach: ${variants}
    do:
      cmd: python -m stages.refine_keypoints ${key}
      deps:
        - stages/refine_keypoints.py
        - drivesfm/refinement
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - data/sequence/images
        - features/${item.keypoints}
        - matches/${key}
      params:
        - refine.enabled
        - refine.dense_features
        - refine.KA
        - variants.${key}.keypoints
      outs:
        - features/refined/${key}
      metrics:
        - timings/refine_keypoints@${key}.json:
            cache: false

  map:
    foreach: ${variants}
    do:
      cmd: python -m stages.map ${key}
      deps:
        - stages/map.py
        - drivesfm/mapping
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - data/sequence/images
        - features/refined/${key}
        - matches/${key}
      params:
        - mapper
        - seed
      outs:
        - models/mapped/${key}
      metrics:
        - timings/map@${key}.json:
            cache: false

  refine_bundle:
    foreach: ${variants}
    do:
      cmd: python -m stages.refine_bundle ${key}
      deps:
        - stages/refine_bundle.py
        - drivesfm/refinement
        - drivesfm/road
        - drivesfm/cityscapes.py
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - data/sequence/images
        - data/masks/labels
        - models/mapped/${key}
      params:
        - refine.enabled
        - refine.dense_features
        - refine.height_prior
        - refine.BA
        - road.classes
        - road.erode
        - road.road_fraction
        - road.ransac
        - road.max_tilt_deg
        - road.seed
      outs:
        - models/refined/${key}
      metrics:
        - timings/refine_bundle@${key}.json:
            cache: false

  road:
    foreach: ${variants}
    do:
      cmd: python -m stages.road ${key}
      deps:
        - stages/road.py
        - drivesfm/road
        - drivesfm/cityscapes.py
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - data/sequence/images
        - data/masks/labels
        - models/refined/${key}
      params:
        - road
        - dataset.camera_height
      outs:
        - road/${key}
      metrics:
        - timings/road@${key}.json:
            cache: false

  evaluate:
    foreach: ${variants}
    do:
      cmd: python -m stages.evaluate ${key}
      deps:
        - stages/evaluate.py
        - drivesfm/metrics.py
        - drivesfm/evaluation.py
        - drivesfm/poses.py
        - data/sequence/frames.txt
        - data/sequence/camera.json
        - data/sequence/poses.txt
        - pairs/${key}/summary.json
        - matches/${key}/summary.json
        - features/refined/${key}/summary.json
        - models/mapped/${key}
        - models/refined/${key}
        - road/${key}/summary.json
        - road/${key}/trajectory.txt
      params:
        - evaluation
        - variants.${key}.label
        - variants.${key}.keypoints
      outs:
        - eval/${key}/trajectory.txt
      plots:
        - eval/${key}/frames.csv:
            cache: false
            x: frame
            y: error_m
            template: plots/frame_errors.json
            title: "${item.label}: per-frame ATE and RPE (m)"
            x_label: frame index
            y_label: error (m)
        - eval/${key}/top_view.csv:
            cache: false
            x: x_m
            y: y_m
            template: plots/top_view.json
            title: "${item.label}: top view, aligned estimate (evaluation.alignment) vs ground truth"
            x_label: along the first heading (m)
            y_label: to its left (m)
      metrics:
        - metrics/${key}.json:
            cache: false
        - timings/evaluate@${key}.json:
            cache: false

  # The rerun recording of a variant (open it: `rerun reports/<variant>.rrd`); drivesfm/view.py.
  # No stage depends on it: the report links the recordings by name.
  view:
    foreach: ${variants}
    do:
      cmd: python -m stages.view ${key}
      deps:
        - stages/view.py
        - drivesfm/view.py
        - drivesfm/cityscapes.py
        - data/sequence
        - data/masks
        - features/all
        - features/moving
        - models/refined/${key}
        - road/${key}
        - eval/${key}/trajectory.txt
        - eval/${key}/frames.csv
      params:
        - view
        - variants.${key}.label
        - variants.${key}.keypoints
      outs:
        - reports/${key}.rrd
      metrics:
        - timings/view@${key}.json:
            cache: false

  report:
    cmd: python -m stages.report
    deps:
      - stages/report.py
      - drivesfm/report.py
      - drivesfm/figures.py
      - drivesfm/provenance.py
      - drivesfm/evaluation.py
      - data/sequence
      - data/masks
      - features/all
      - features/static
      - features/moving
      - eval
      - metrics
      - road
    params:  # every top-level key but executor, which changes no result (tests/test_executor.py)
      - params.yaml:
          - segment
          - dataset
          - features
          - matching
          - mapper
          - refine
          - road
          - variants
          - seed
          - temporal
          - evaluation
          - report
          - view
          - inputs
          - keypoint_sets
    outs:
      - reports/report.md:
          cache: false
      - reports/figures:
          cache: false
    metrics:
      - timings/report.json:
          cache: false
