"""Robots and their worlds. One sub-package per robot: its MJCF files, its environment
(``reset/step``), its terrain generator and its kinematics live together (mujoco_playground's
layout), shipped as package data so a non-editable install works."""
