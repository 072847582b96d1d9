"""Forward kinematics of the car-like platform and the n-link arm (section 3, remark).

Pure NumPy. Every function takes the state vector in the paper's order

    x = (x0, y0, ϑ, v, ϖ, θ0, θ1, ..., θn, ω0, ω1, ..., ωn)  ∈ R^{2n+7}

and a :class:`RobotGeometry`. Angles are radians, lengths feet. θ0 is the yaw of the
rotatable base relative to the platform's longitudinal axis; θi (i ≥ 1) is the angle of
link i measured from the horizontal plane (absolute, not relative to the previous link).

Frames: W is the world; the platform's unit heading is h = (cos ϑ, sin ϑ, 0) and its unit
right-hand direction r = (sin ϑ, −cos ϑ, 0) (section 5.2: side 3 is at +w/2 · r).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(frozen=True)
class RobotGeometry:
    """The robot's dimensions, derived from a scenario's ``robot`` section.

    Attributes:
        axle_distance: ℓ0 [ft].
        axle_length: w [ft].
        safety_margin: ε [ft].
        base_height: a, height of the arm's anchor point [ft].
        link_lengths: ℓ1..ℓn [ft].
    """

    axle_distance: float
    axle_length: float
    safety_margin: float
    base_height: float
    link_lengths: tuple[float, ...]

    @property
    def n(self) -> int:
        """The number of links."""
        return len(self.link_lengths)

    @property
    def half_length(self) -> float:
        """(ℓ0 + 2ε)/2, half the length of the platform's safety rectangle [ft]."""
        return 0.5 * (self.axle_distance + 2.0 * self.safety_margin)

    @property
    def half_width(self) -> float:
        """w/2 [ft]."""
        return 0.5 * self.axle_length

    @classmethod
    def from_config(cls, robot) -> RobotGeometry:
        """Builds from a ``config.Robot`` (or anything with the same attribute names)."""
        return cls(
            axle_distance=float(robot.axle_distance),
            axle_length=float(robot.axle_length),
            safety_margin=float(robot.safety_margin),
            base_height=float(robot.base_height),
            link_lengths=tuple(float(ell) for ell in robot.link_lengths),
        )


class StateIndex:
    """Indices into the state vector for n links (the paper's order, section 3)."""

    X0, Y0, HEADING, V, VARPI = 0, 1, 2, 3, 4

    def __init__(self, n: int):
        if n < 1:
            raise ValueError(f"the arm needs at least one link, got n = {n}")
        self.n = n
        self.size = 2 * n + 7
        self.theta = slice(5, 6 + n)  # θ0..θn
        self.omega = slice(6 + n, 7 + 2 * n)  # ω0..ωn
        self.control_size = n + 3  # (ρ1, ρ2, σ0..σn)

    def names(self) -> list[str]:
        """Names of the state elements, e.g. for plots and logs."""
        n = self.n
        return (
            ["x0", "y0", "heading", "v", "varpi"]
            + [f"theta{i}" for i in range(n + 1)]
            + [f"omega{i}" for i in range(n + 1)]
        )

    def control_names(self) -> list[str]:
        return ["rho1", "rho2"] + [f"sigma{i}" for i in range(self.n + 1)]


def platform_axes(heading):
    """Unit heading h and unit right-hand direction r of the platform in W, each (3,)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([c, s, 0.0]), np.array([s, -c, 0.0])


def link_directions(yaw, theta):
    """Unit direction of each link in W.

    Args:
        yaw: ϑ + θ0, the arm's azimuth [rad].
        theta: θ1..θn [rad], shape (n,).

    Returns:
        (n, 3) array; row i−1 is u_i = (cos θi cos ψ, cos θi sin ψ, sin θi).
    """
    theta = np.asarray(theta)
    ct = np.cos(theta)
    return np.stack([ct * np.cos(yaw), ct * np.sin(yaw), np.sin(theta)], axis=-1)


def link_direction_derivatives(yaw, theta):
    """∂u_i/∂θi for each link, shape (n, 3)."""
    theta = np.asarray(theta)
    st = np.sin(theta)
    return np.stack([-st * np.cos(yaw), -st * np.sin(yaw), np.cos(theta)], axis=-1)


def joint_positions(x, robot: RobotGeometry):
    """Positions in W of the arm's anchor and of every link's far end.

    Returns:
        (n+1, 3) array: row 0 is the anchor (x0, y0, a); row i is (x_i, y_i, z_i), the end of
        link i; row n is the end-effector.
    """
    x = np.asarray(x)
    n = robot.n
    u = link_directions(x[2] + x[5], x[6 : 6 + n])
    steps = np.asarray(robot.link_lengths)[:, None] * u
    anchor = np.array([x[0], x[1], robot.base_height])
    return np.vstack([anchor, anchor + np.cumsum(steps, axis=0)])


def end_effector(x, robot: RobotGeometry):
    """p_WE, the end-effector position (x, y, z) in W [ft], shape (3,)."""
    return joint_positions(x, robot)[-1]


def end_effector_trajectory(states, robot: RobotGeometry):
    """End-effector positions for a (T, 2n+7) array of states, shape (T, 3)."""
    states = np.atleast_2d(states)
    n = robot.n
    yaw = states[:, 2] + states[:, 5]
    u = link_directions(yaw[:, None], states[:, 6 : 6 + n])  # (T, n, 3)
    reach = np.einsum("tnk,n->tk", u, np.asarray(robot.link_lengths))
    anchor = np.stack(
        [states[:, 0], states[:, 1], np.full(len(states), robot.base_height)], axis=-1
    )
    return anchor + reach


#: Names of the platform's four side faces, in the paper's order (section 5.2).
SIDE_NAMES = ("front", "rear", "right", "left")

#: Names of the platform's corners, in the order of :func:`platform_corners`.
CORNER_NAMES = ("front-right", "rear-right", "front-left", "rear-left")


def platform_sides(x, robot: RobotGeometry):
    """The four vertical side faces of the platform's safety box (section 5.2).

    Each face is the rectangle {c + s·u + t·e : |s| ≤ 1, |t| ≤ 1}, with u its horizontal
    half-extent vector and e = (0, 0, a/2) its vertical one: it stands from the ground (z = 0)
    to the height a. Order: front, rear, right, left.

    Returns:
        (centers, half_u, half_e), each (4, 3).
    """
    h, r = platform_axes(x[2])
    lh, hw, a = robot.half_length, robot.half_width, robot.base_height
    centre = np.array([x[0], x[1], 0.5 * a])
    centers = centre + np.stack([lh * h, -lh * h, hw * r, -hw * r])
    half_u = np.stack([hw * r, hw * r, lh * h, lh * h])
    half_e = np.tile(np.array([0.0, 0.0, 0.5 * a]), (4, 1))
    return centers, half_u, half_e


def platform_corners(x, robot: RobotGeometry):
    """The platform's corners (x, y) in W, shape (4, 2), in :data:`CORNER_NAMES` order."""
    h, r = platform_axes(x[2])
    lh, hw = robot.half_length, robot.half_width
    centre = np.array([x[0], x[1]])
    signs = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    return centre + signs[:, :1] * lh * h[:2] + signs[:, 1:] * hw * r[:2]


def platform_velocity(x, robot: RobotGeometry):
    """(ẋ0, ẏ0) from system (3): the platform centre's velocity [ft/s]."""
    c, s = np.cos(x[2]), np.sin(x[2])
    half = 0.5 * robot.axle_distance
    return np.array([x[3] * c - half * x[4] * s, x[3] * s + half * x[4] * c])


def dynamics(x, u, robot: RobotGeometry):
    """ẋ = f(x, u), system (3).

    Runs on float arrays and on object arrays of AutoDiffXd or symbolic Expression (NumPy's
    ``cos``/``sin`` call the scalars' own), as the plant's scalar conversion needs.

    Args:
        x: the state (2n+7,).
        u: the control (ρ1, ρ2, σ0..σn), shape (n+3,).

    Returns:
        ẋ, shape (2n+7,), of the common type of x and u.
    """
    x, u = np.asarray(x), np.asarray(u)
    n = robot.n
    xdot = np.empty(2 * n + 7, dtype=np.result_type(x, u))
    if xdot.dtype == object:
        # Drake's Expression keeps its cells in NaN-boxed doubles, which can leave the
        # floating-point "invalid" flag set; NumPy's object loops would report it as a
        # warning about a value that is not there.
        with np.errstate(invalid="ignore"):
            xdot[0:2] = platform_velocity(x, robot)
    else:
        xdot[0:2] = platform_velocity(x, robot)
    xdot[2] = x[4]
    xdot[3] = u[0]
    xdot[4] = u[1]
    xdot[5 : 6 + n] = x[6 + n :]
    xdot[6 + n :] = u[2:]
    return xdot
