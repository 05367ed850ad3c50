"""planning: arm motion among obstacles unknown in advance (paper sec. 5.2).

``gantry`` (the fixed-base system as a planning problem: joints, collision checks with
the live map, IK), ``rrt`` (OMPL's RRT-Connect and path simplification), ``timing``
(Drake's Toppra), ``monitor`` (plan execution: re-check at every map update, stop,
replan), ``unknown_space_guard`` (brake before unseen space), ``look_ahead`` (where the
pan-tilt points the scanner), ``executive`` (the Drake system that makes the run's
decisions: map assembly, the guard's assumed cells, the aim, the way-points' sequence),
``path_follower`` (the joint servo references). The experiment itself is
``sims/obstacles.py``; its bench ``sims/benches/planning.py``.
"""
