"""3-D stage: cloud pre-processing (outliers, down-sampling, plane, segmentation) and 3-D edge detectors."""
