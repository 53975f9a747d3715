"""Links from the workstation to the vehicles' autopilots.

``gcs.adapters.links.mavlink`` (a package) is MAVLink 2 over pymavlink; import from it,
not from here, so that importing this package (e.g. for :mod:`.url` or :mod:`.keys`,
which :mod:`gcs.config` uses) does not pull in the link. :mod:`.flavours` (the PX4 and
ArduPilot mode tables) sits here too, beside the package: the simulated autopilot
reads the same numbers without importing the link (its sockets and threads).
"""
