"""perception: clouds and navigation to world knowledge: navigation sensors and
estimates, motion-distortion correction (GTSAM), the occupancy map (OctoMap), the self
filter, object pose, recognition and tracking (Open3D), grasp poses. See
docs/architecture.md."""
