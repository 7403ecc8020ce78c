"""zenav simulator: pybullet world, multirotor, lidar, and an emulated autopilot and RPLidar
at their real interfaces (MAVLink 2 over UDP, RPLidar protocol on a pty).  See README.md.

Cores (no Zenoh): :mod:`sim.world`, :mod:`sim.control`, :mod:`sim.simulator`,
:mod:`sim.lidar`, :mod:`sim.autopilot`, :mod:`sim.runner`; shell: :mod:`sim.service`;
benchmark: :mod:`sim.bench`.
"""
