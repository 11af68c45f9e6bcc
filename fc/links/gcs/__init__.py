"""The ground-station link as a package, laid out like PX4's mavlink module:

    server.py    GcsServer: sockets, receive and dispatch, stream scheduling, flush (mavlink_main /
                 mavlink_receiver)
    link.py      one UDP socket and its peers; receive-side limits
    streams.py   the telemetry builders and their default rates (PX4's stream classes)
    commands.py  COMMAND_LONG / COMMAND_INT as a dispatch table
    params.py    the parameter protocol (mavlink_parameters)
    mission.py   the mission protocol (mavlink_mission)
    services.py  heartbeat, SET_MODE, offboard setpoints, TIMESYNC, SETUP_SIGNING, and the file
                 services (MAVLink FTP, log download; GcsHost: what the host gives them)
"""
from .link import LinkConfig, instance_links
from .server import GcsServer, Telemetry
from .services import GcsHost
from .streams import DEFAULT_RATES_HZ

__all__ = ["DEFAULT_RATES_HZ", "GcsHost", "GcsServer", "LinkConfig", "Telemetry", "instance_links"]
