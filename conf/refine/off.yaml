# No featuremetric refinement: keypoints and reconstruction are passed through unchanged.
enabled: false
