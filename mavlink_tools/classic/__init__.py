"""Scripts in the style of PX4's MAVSDK-Python examples, on MAVSDK-Python's *classic* API: the
gRPC wrapper, published as ``mavsdk-grpc`` and imported as ``mavsdk_grpc`` (``from mavsdk_grpc
import System``; ``import mavsdk_grpc as mavsdk`` runs PX4's examples unchanged). The ``mavsdk``
package itself is now MAVSDK 4's native binding, a different API (mavlink_tools/mavsdk_check.py,
mavlink_tools/mavsdk_session.py); docs/GCS.md says which serves which.

    python -m mavlink_tools.classic.takeoff_and_land [--url udpin://0.0.0.0:14540] [--grpc-port 50051]

One flight each, against ``fc --sitl`` on its API link (udp 14540+N): ``takeoff_and_land``,
``offboard_position_ned``, ``offboard_velocity_body``, ``offboard_attitude``, ``mission``,
``telemetry``. Each prints ``ok STEP`` / ``FAIL STEP: why`` and a final ``SUMMARY {json}`` (with
``t``: the flight's first and last simulated second, from ATTITUDE's time stamps, the clock of
the simulator's truth log), and exits 0 only if every step passed. Waits are in the vehicle's
simulated time, so a script means the same at any ``sim-bridge --speed``. The embedded
mavsdk_server (a subprocess the package starts on ``--grpc-port``) is stopped at exit. Run
under a hard timeout (tests/test_mavsdk_session.py does).
"""
