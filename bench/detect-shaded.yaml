# The shaded edge model on for rgb and mono (docs/detection.md, "Shaded edge model"):
# the detector of the shaded-edge rows in docs/calibration.md.
#   python bench/joint_accuracy.py --detect-config bench/detect-shaded.yaml --cache bench/.cache/joint-shaded
edge_model_shading: {rgb: 8, mono: 8}
