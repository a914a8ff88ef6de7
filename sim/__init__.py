"""Vine-robot simulator: physics, scenes, 19-camera renderer, scripted expert, the in-process `SimRobot`
(`panovine.sim.robot`). It imports only the shared core: what combines it with the host library (the
full-stack simulation) and with the policy (evaluation) lives in the app ring.
"""
