"""What the dead-code finder (vulture, tests/unit/test_dead_code.py) reports and why each stays.

Each line names something vulture sees no reader of; the comment says who reads it."""
# ruff: noqa
_ = object()

# -- read by a library, not by our code: attributes its API defines
_.robust_parsing            # pymavlink: keep parsing after a bad byte (mavutil connections)
_.first_byte                # pymavlink: resynchronise on the next frame start
_.secret_key                # pymavlink: MAVLink 2 signing key
_.sign_outgoing             # pymavlink: sign what is sent
_.allow_unsigned_callback   # pymavlink: which unsigned packets are accepted
_.relinearizeSkip           # gtsam.ISAM2Params
_.dtr                       # pyserial: the RPLidar A1 adapter's motor line
_.checkMotion               # OMPL calls it on the motion validator
_.on_subscribe              # foxglove-sdk: the WebSocket server calls its listener's on_subscribe
_.on_unsubscribe            # foxglove-sdk: and on_unsubscribe
__new__                     # OMPL's state validity checker wrapper (nanobind)

# -- loaded by name: deploy/registry.py imports each service class from a string
GroundStationService
LocalPlannerService
MapperService
RecorderService
SimService

# -- read through getattr with the name as a string (sim/control.py, _axis)
_._xy_mode
_._z_mode

# -- a protocol's or a schema's complete vocabulary: named for the reader of the code and logs
CANCELLED                   # MAV_RESULT 6
FORCE_SET                   # SET_POSITION_TARGET type_mask bit 9
ARDUCOPTER                  # Personality member (the default, chosen by value)
hessian                     # MatchResult field: the match's information matrix
in_collision                # SimState field
covariance                  # Pose message field (a schema field)
realtime_factor             # SimTruth message field (a schema field)

# -- instrumentation: counters and last results kept on stats records and cores, for a user
#    inspecting a running object (debugger, REPL); each costs an addition
_.segment_checks            # ValidityChecker: collision checks made
_.tiles_sent                # TilePublisher: tiles sent so far
_.last_match                # SlamFrontEnd: the last scan match, with its score and Hessian
tx_messages                 # emulated autopilot: MAVLink messages sent
tx_errors
_.tx_messages
_.tx_errors
bytes_out                   # emulated RPLidar: bytes written to the pty, and dropped
bytes_dropped
_.bytes_out
_.bytes_dropped

# -- read by pytest and selenium
pytestmark                  # pytest: a module's marks
_needs_netns                # pytest: an autouse fixture
pytest_ignore_collect       # pytest: a conftest hook (tests/sitl is collected only when named)
_.binary_location           # selenium ChromeOptions: which chromium to drive
