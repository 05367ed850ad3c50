"""uvms: the robots of the underwater vehicle-manipulator stack.

Drake plant builders, hydrodynamics, thrusters, ocean current, frames, typed configuration,
logs and the ``uvms`` command. The sensor lives in ``scanner``, world knowledge in
``perception``, motion in ``planning`` and ``control``, and closed-loop runs in ``sims``.
"""

__version__ = "0.1.0"
