"""The scanner's five-step calibration (paper sec. 4.1) and its datasets."""
