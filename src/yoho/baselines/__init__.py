"""Classical baselines (FPFH + RANSAC through Open3D, an optional extra)."""
