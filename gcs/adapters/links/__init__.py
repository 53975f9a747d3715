"""Links from the workstation to the vehicles' autopilots.

``gcs.adapters.links.mavlink.MavlinkLink`` is the GCS side of one MAVLink 2 link (pymavlink). It
is imported from its module, not from here, so that importing this package does not pull
in pymavlink.
"""
