"""Vine-robot simulator: physics, scenes, 19-camera renderer, scripted expert, the in-process SimRobot."""
