# No refinement: keypoints and reconstruction are passed through unchanged (no KA, no
# height-prior BA, no featuremetric BA).
enabled: false
