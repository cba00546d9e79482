"""Discrete projection (spec §2.3): componentwise clipping to the parameter box.

For a diagonal adaptation gain, clipping theta_hat + increment to [theta_min, theta_max] coincides with
the projection mapping (2.9): an increment pushing outward at a bound is dropped, anything else passes.
"""


def clip(value: float, lo: float, hi: float) -> float:
    return lo if value < lo else hi if value > hi else value


def project(theta: list[float], increment: list[float], lo: list[float], hi: list[float]) -> None:
    """theta <- clip(theta + increment), in place, componentwise."""
    for i in range(len(theta)):
        x = theta[i] + increment[i]
        theta[i] = lo[i] if x < lo[i] else hi[i] if x > hi[i] else x
