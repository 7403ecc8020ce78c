"""fc_bridge: the MAVLink bridge between zenav and an ArduPilot / PX4 autopilot.

Pure cores (no sockets, no Zenoh): ``frames`` (ENU <-> NED), ``targets`` (SET_POSITION_TARGET
type masks), ``setpoints`` (TTL gate, stream decision), ``modes`` (personalities, GUIDED
re-assertion, PX4 stream gate), ``link`` (heartbeat monitor), ``signing`` (keys, timestamps),
``url`` (connection URLs), ``telemetry`` (MAVLink -> ENU snapshot), ``commands`` (operator
command sequencing).  I/O: ``connection`` (pymavlink transport), ``bridge`` (threads, no Zenoh),
``service`` (the Zenoh shell), ``bench`` and ``simlink`` (the emulated autopilot for tests).
``settings``: ``[services.fc_bridge]``, each setting with its one default.
"""
