"""Python side of the firmware: the native simulated bus (ctypes) and `panovine firmware-sim`."""
