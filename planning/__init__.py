"""planning: arm motion among obstacles unknown in advance (paper sec. 5.2).

``gantry`` (the fixed-base system as a planning problem: joints, collision checks with
the live map, IK), ``rrt`` (OMPL's RRT-Connect and path simplification), ``timing``
(Drake's Toppra), ``monitor`` (plan execution: re-check at every map update, stop,
replan), ``look_ahead`` (where the pan-tilt points the scanner), ``bench`` (``uvms bench
planning``). The experiment itself is ``sims/obstacles.py``.
"""
