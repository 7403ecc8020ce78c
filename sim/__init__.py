"""zenav simulator: pybullet world, multirotor, lidar, and an emulated autopilot and RPLidar
at their real interfaces (MAVLink 2 over UDP, RPLidar protocol on a pty), or real ArduCopter
firmware (SITL) with the world as its physics.  See sim/README.md.

Cores (no Zenoh): :mod:`zenav.sim.world`, :mod:`zenav.sim.control`, :mod:`zenav.sim.simulator`,
:mod:`zenav.sim.lidar`, :mod:`zenav.sim.autopilot`, :mod:`zenav.sim.runner`, :mod:`zenav.sim.motors`,
:mod:`zenav.sim.jsonphysics`, :mod:`zenav.sim.sitl` (SITL's lockstep physics), :mod:`zenav.sim.conformance`;
shell: :mod:`zenav.sim.service`; benchmark: :mod:`zenav.sim.bench`.
"""
