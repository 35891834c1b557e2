"""Image-side discontinuity detector: improved YOLOv8 (ECA + BiFPN + SIoU), written from the papers.

Modules: :mod:`boxes` (box ops, IoU family, SIoU, NMS), :mod:`model` (``JointDetector``),
:mod:`loss` (TAL assigner + BCE/SIoU/DFL loss), :mod:`decode` (post-processing, letterbox),
:mod:`train` (dataset, training loop, checkpoints, mAP@0.5).
"""
