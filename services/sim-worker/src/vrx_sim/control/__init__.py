"""The controller module: input admission, per-component mappings, pose filters and IK."""
