"""Drivers of the real robot: serial link, bus client (transport only) with joint control and pressure on top,
robot config, calibration fitting, spool motor (CAN), cameras, joystick, and `HardwareRobot`. The commands
that use them (`panovine bus`, `teleop`, `deploy`) are in the app ring."""
