"""A damped pendulum held at its bottom by a feedback-linearising controller, with a
quadratic CLF: a nonlinear plant of one's own for ``model: python`` (docs/your_system.md).

The plant, with theta the angle from the bottom and omega = theta':

    theta' = omega,    omega' = -(g / l) sin(theta) - (b / (m l^2)) omega + u / (m l^2).

The feedback cancels the nonlinearity and places the poles of the error dynamics:

    U(x) = m l^2 ((g / l) sin(theta) + (b / (m l^2)) omega - k1 theta - k2 omega),

so that the closed loop is x' = A_cl x with A_cl = [[0, 1], [-k1, -k2]]. The CLF is
V(x) = x'Px with P solving A_cl'P + P A_cl = -I, so W(x, U(x)) = -|x|^2 <= -lambda V with
lambda = 1 / lambda_max(P): gamma(v) = lambda v, Gamma(s) = ln(s) / lambda (Example 1 of the
paper), given here in closed form. The module needs numpy only; it does not import lyapet.
"""
import numpy as np


class Pendulum:
    """The pendulum, its feedback and CLF (the protocol of docs/your_system.md).

    Parameters
    ----------
    m, length, b, g : float
        Mass [kg], length [m], damping [N m s] and gravity [m/s^2].
    k1, k2 : float
        Gains of the linearised error dynamics (poles: roots of s^2 + k2 s + k1).
    """

    state_names = ("theta", "omega")
    input_names = ("torque",)
    gamma_nondecreasing = True
    Gamma_low = -np.inf          # ln s / lambda: -inf at 0 (exponential decay)
    Gamma_high = np.inf

    def __init__(self, m=1.0, length=1.0, b=0.1, g=9.81, k1=4.0, k2=4.0):
        self.params = {"m": m, "l": length, "b": b, "g": g}
        self.k1, self.k2 = k1, k2
        self.u_bound = 50.0                       # the motor's torque limit [N m]
        A_cl = np.array([[0.0, 1.0], [-k1, -k2]])
        # A_cl'P + P A_cl = -I, solved as a linear system in the entries of P
        n = 2
        L = np.kron(np.eye(n), A_cl.T) + np.kron(A_cl.T, np.eye(n))
        self.P = np.linalg.solve(L, -np.eye(n).ravel()).reshape(n, n)
        self.P = 0.5 * (self.P + self.P.T)
        self.lam = 1.0 / float(np.max(np.linalg.eigvalsh(self.P)))

    def f(self, t, x, u, params):
        """The pendulum's right-hand side (one state or a batch: last axis)."""
        p = params
        theta, omega = x[..., 0], x[..., 1]
        acc = (-(p["g"] / p["l"]) * np.sin(theta) - p["b"] / (p["m"] * p["l"] ** 2) * omega
               + u[..., 0] / (p["m"] * p["l"] ** 2))
        return np.stack([omega, acc], axis=-1)

    def U(self, x):
        """The feedback-linearising control."""
        p = self.params
        theta, omega = x[..., 0], x[..., 1]
        ml2 = p["m"] * p["l"] ** 2
        v = -self.k1 * theta - self.k2 * omega
        return (ml2 * ((p["g"] / p["l"]) * np.sin(theta) + p["b"] / ml2 * omega + v))[..., None]

    def V(self, x):
        """V(x) = x'Px."""
        return np.einsum("...i,ij,...j->...", x, self.P, x)

    def grad_V(self, x):
        """V'(x) = 2 P x."""
        return 2.0 * x @ self.P

    def gamma(self, v):
        """gamma(v) = lambda v."""
        return self.lam * v

    def Gamma(self, s):
        """Gamma(s) = ln(s) / lambda."""
        return np.log(s) / self.lam

    def Gamma_inv(self, r):
        """Gamma^-1(r) = exp(lambda r)."""
        return np.exp(self.lam * r)


def make(params=None):
    """The factory lyapet calls: ``params`` (optional) = [m, l, b, g, k1, k2]."""
    return Pendulum(*params) if params is not None else Pendulum()
