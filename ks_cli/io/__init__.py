"""Domain objects <-> artifact trees, one module per artifact kind (HDF5 itself lives in ks_cli.artifacts)."""
