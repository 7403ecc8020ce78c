"""zenav shared package: key expressions, message schemas, bus, configuration, service base.

Every service imports these; nothing here knows about a particular service.

- :mod:`zenav.keys`      every key expression (no other file spells one)
- :mod:`zenav.messages`  every message schema, with validation on decode
- :mod:`zenav.bus`       Zenoh session from configuration, typed pub/sub/query, liveliness
- :mod:`zenav.config`    one TOML file per host plus CLI overrides
- :mod:`zenav.service`   service lifecycle, signals, health token and heartbeat
- :mod:`zenav.log`       structured, rate-limited logging
"""

__version__ = "0.1.0"
DEFAULT_VEHICLE = "uav1"
