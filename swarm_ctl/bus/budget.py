"""What one agent puts on the swarm bus, in bytes/s, from the bus's rates per message kind (pure).

Each publication is one UDP datagram (28 bytes of IPv4 + UDP headers) holding the agent's
GLOBAL_POSITION_INT, its FOLLOW_TARGET when due, its CAMERA_TRACKING_GEO_STATUS ray when it has a fresh
detection, and the 1 Hz HEARTBEAT; a ray due between two positions makes a publication of its own::

    publications/s  p = r_pos + max(0, r_ray − r_pos)          (rays ride on positions where they can)
    bytes/s         = p · 28 + r_pos·b_GPI + r_tgt·b_FT + r_ray·b_ray + 1·b_HB      (b_k signed or not)

with ``r_tgt = min(target_rate_hz or r_pos, r_pos)`` and
``r_ray = min(ray_rate_hz or r_det, r_det, 2·r_pos)`` (``r_det`` the camera's detection rate).
A shared channel of N agents carries N times that.
"""

from __future__ import annotations

from swarm_ctl.wire.sizes import frame_bytes

#: IPv4 (20) + UDP (8) header bytes per datagram
UDP_IPV4_OVERHEAD_B = 28


def bus_bytes_per_agent_s(rate_hz: float, target_rate_hz: float | None, ray_rate_hz: float | None,
                          detection_rate_hz: float, *, signed: bool = False) -> dict[str, float]:
    """Bytes/s per message kind and in total (module docstring), for one agent."""
    r_pos = rate_hz
    r_tgt = min(target_rate_hz if target_rate_hz is not None else r_pos, r_pos)
    r_ray = min(ray_rate_hz if ray_rate_hz is not None else detection_rate_hz, detection_rate_hz, 2 * r_pos)
    pubs = r_pos + max(0.0, r_ray - r_pos)
    kinds = {
        "position": r_pos * frame_bytes("GLOBAL_POSITION_INT", signed),
        "target": r_tgt * frame_bytes("FOLLOW_TARGET", signed),
        "ray": r_ray * frame_bytes("CAMERA_TRACKING_GEO_STATUS", signed),
        "status": 1.0 * frame_bytes("HEARTBEAT", signed),
        "udp": pubs * UDP_IPV4_OVERHEAD_B,
    }
    kinds["total"] = sum(kinds.values())
    return kinds
