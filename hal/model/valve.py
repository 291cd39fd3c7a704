"""Proportional 5/3 valve: voltage -> spool command, spool dynamics, orifice area per path.

Spool position x is normalised to [-1, 1]. x > 0 connects the rod side (chamber 2) to
supply and the bore side (chamber 1) to exhaust, which raises the tendon tension; x < 0 the
reverse. At the centre every path keeps a small leak area that closes linearly over
`leak_overlap` of spool travel once the path's land overlaps.
"""

from hal.model.jit import jit


@jit
def spool_command(u, P):
    """Spool position the valve settles at for voltage u (linear x_s = K u around the centre)."""
    x = (u - P.u_center) / P.u_half
    if x > 1.0:
        return 1.0
    if x < -1.0:
        return -1.0
    return x


@jit
def spool_voltage(x, P):
    """Inverse of spool_command: voltage for a spool position in [-1, 1]."""
    if x > 1.0:
        x = 1.0
    elif x < -1.0:
        x = -1.0
    return P.u_center + x * P.u_half


@jit
def spool_accel(x, v, x_cmd, P):
    """Second-order spool dynamics: x'' = w^2 (x_cmd - x) - 2 zeta w x'."""
    w = P.w_spool
    return w * w * (x_cmd - x) - 2.0 * P.z_spool * w * v


@jit
def path_area(s, P):
    """Effective area c_f A of one flow path whose land is opened by s (s < 0: overlapped), m^2."""
    if s >= 0.0:
        if s > 1.0:
            s = 1.0
        return P.cfA_max * (P.leak + (1.0 - P.leak) * s)
    a = 1.0 + s / P.leak_overlap
    if a <= 0.0:
        return 0.0
    return P.cfA_max * P.leak * a


@jit
def path_opening(area_eff, P):
    """Inverse of path_area on the opening side: land opening s in [0, 1] for a wanted area.

    Areas below the centre leak give 0 (the valve cannot restrict an opening path below its
    leak without closing the other side's supply); above full area give 1.
    """
    a = area_eff / P.cfA_max
    if a <= P.leak:
        return 0.0
    s = (a - P.leak) / (1.0 - P.leak)
    return 1.0 if s > 1.0 else s


@jit
def cylinder_areas(x, P):
    """Effective areas (bore supply, bore exhaust, rod supply, rod exhaust) at spool position x."""
    return path_area(-x, P), path_area(x, P), path_area(x, P), path_area(-x, P)


@jit
def net_rate(x, g_plus, g_minus, P):
    """Tension rate of one cylinder's four paths at spool position x, N/s (piston motion aside).

    g_plus (> 0): tension rate per unit effective area of the paths that x > 0 opens (supply
    -> rod side, bore side -> exhaust); g_minus (> 0): of the paths that x < 0 opens. Every
    path carries its area from `path_area`, the closing ones their centre leak too, so at
    x = 0 the rate is the centre leak's drift cfA_max leak (g_plus - g_minus), not zero.
    """
    return path_area(x, P) * g_plus - path_area(-x, P) * g_minus


@jit
def spool_for_rate(rate, g_plus, g_minus, P):
    """Inverse of net_rate: the spool position in [-1, 1] that gives tension rate `rate`.

    net_rate is continuous, piecewise linear and increasing in x (g_plus, g_minus > 0):
    from the centre to +-leak_overlap the opening path grows while the closing path's leak
    shuts, beyond that only the opening path grows. So the inverse has no dead zone and no
    kink in gain at the centre, which the opening-path-only inverse `path_opening` has (it
    ignores the closing paths' leak: demands below the leak give the centre, whose net rate
    is the drift, and just above it the real gain is 1 + leak / ((1 - leak) leak_overlap),
    1.3 with the shipped valve).
    """
    a = P.cfA_max
    lk = P.leak
    ov = P.leak_overlap
    r0 = a * lk * (g_plus - g_minus)
    if rate >= r0:
        slope = a * (g_plus * (1.0 - lk) + g_minus * lk / ov)
        x = (rate - r0) / slope if slope > 0.0 else 1.0
        if x > ov:
            x = (rate / (a * g_plus) - lk) / (1.0 - lk) if g_plus > 0.0 else 1.0
        return 1.0 if x > 1.0 else x
    slope = a * (g_minus * (1.0 - lk) + g_plus * lk / ov)
    x = (r0 - rate) / slope if slope > 0.0 else 1.0
    if x > ov:
        x = (-rate / (a * g_minus) - lk) / (1.0 - lk) if g_minus > 0.0 else 1.0
    return -1.0 if x > 1.0 else -x
