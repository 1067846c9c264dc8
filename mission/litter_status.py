"""The litter tracks as `mission status` shows them (pure, no numpy: the status command stays light).

One line per confirmed track of robot 1's newest `LitterTracks` message (mission.litter_tracker's
records, world frame), at most `STATUS_WIDTH` characters::

    litter 1 prior   x   1.23 y   4.56 m ±0.12 m  drift 0.31 m/s to 172°  seen 0.4 s ago (212)

`±`: the position's 1-σ radius (the largest eigenvalue of its covariance); `drift`: the tracked
velocity, its heading in the world frame (x north = 0°, y west = 90°); `seen`: the age of the newest
observation, "never" for a prior not seen yet; in brackets the observations used."""
from __future__ import annotations

import math

STATUS_WIDTH = 100


def sigma_xy(cov_upper: list) -> float:
    """1-σ radius [m] of a track's position from the 10 upper-triangle terms of its 4x4 covariance."""
    xx, xy, yy = float(cov_upper[0]), float(cov_upper[1]), float(cov_upper[4])
    mean, half = 0.5 * (xx + yy), math.sqrt(max(0.25 * (xx - yy) ** 2 + xy * xy, 0.0))
    return math.sqrt(max(mean + half, 0.0))


def litter_lines(msg, age: float | None, now_wall: float, limit: int = 6) -> list[str]:
    """The status lines of the litter tracks `msg` (mission.link.messages.LitterTracks or None), received
    `age` s ago; `now_wall` the ground's Unix time (the age of each track's last sighting)."""
    if msg is None:
        return []
    shown = [tr for tr in msg.tracks if tr.get("confirmed", True)]
    head = (f"litter: {len(shown)} tracked" + (f", {len(msg.tracks) - len(shown)} tentative"
                                                if len(msg.tracks) > len(shown) else "")
            + f" ({msg.frames} frames)" + ("" if age is None else f", {age:.1f} s ago"))
    lines = [head[:STATUS_WIDTH]]
    for tr in shown[:limit]:
        x, y = tr["xy"]
        vx, vy = tr["v"]
        speed = math.hypot(vx, vy)
        heading = math.degrees(math.atan2(vy, vx)) % 360.0
        last = tr.get("last_seen")
        seen = "never" if last is None else f"{max(now_wall - float(last), 0.0):.1f} s ago"
        line = (f"litter {tr['id']:<2d}{' prior' if tr.get('prior') else '      '}  x {x:6.2f} y {y:6.2f} m "
                f"±{sigma_xy(tr['cov']):.2f} m  drift {speed:.2f} m/s to {heading:3.0f}°  seen {seen} ({tr['n']})")
        lines.append(line[:STATUS_WIDTH])
    if len(shown) > limit:
        lines.append(f"litter: {len(shown) - limit} more not shown")
    return lines


__all__ = ["litter_lines", "sigma_xy", "STATUS_WIDTH"]
