"""The Unitree A1 on the paper's 80 heightfield worlds: ``env`` (A1Env, reset/step under PMTG),
``terrain`` (the 4 x 20 grid of slopes, stairs, uneven ground and beams), ``kinematics``
(analytic leg IK/FK), and the MJCF beside them (``a1.xml`` from ``make_a1.py``, ``scene.xml``)."""
