"""The outer ring: every `panovine` command, the one place that builds a robot from a config, and the one
control loop that teleoperation, recording, deployment and evaluation all run.

It is the only part of the package that combines layers (the full-stack simulation, evaluation rollouts);
it imports them all and nothing imports it (tests/test_layers.py checks both).
"""
