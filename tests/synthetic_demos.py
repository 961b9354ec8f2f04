"""Small synthetic demo sets shared by the core's tests (the same draws as each test had before)."""

import numpy as np

DT = 0.02  # sampling step of every set here, s


def shape(z, amp):
    """A 3-DoF movement as a function of the phase z (n,) -> (n, 3)."""
    return np.stack([amp[0] * np.sin(2 * np.pi * z), amp[1] * np.cos(np.pi * z), amp[2] * z ** 2], 1)


def three_dof_demos(noise=0.01, n=15, seed=0):
    """n demos of `shape` (amplitudes 1 +- 0.1) lasting 1.6-2.4 s, with white noise of sd ``noise``."""
    g = np.random.default_rng(seed)
    demos = []
    for _ in range(n):
        k = int(round(g.uniform(1.6, 2.4) / DT)) + 1
        z = np.linspace(0, 1, k)
        demos.append(shape(z, 1 + 0.1 * g.standard_normal(3)) + noise * g.standard_normal((k, 3)))
    return demos


def off_span_demos(K, seed=0):
    """K 2-DoF demos of 50-80 rows with a 7-cycle ripple outside a 6-basis span, noise sd 1e-3."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(K):
        T = int(rng.integers(50, 80))
        t = np.linspace(0, 1, T)
        a, b = 1 + 0.1 * rng.standard_normal(2)
        Y = np.stack([a * np.sin(2 * np.pi * t), b * np.cos(np.pi * t)], 1)
        Y += 0.02 * np.sin(2 * np.pi * 7 * t + rng.uniform(0, 6))[:, None]  # outside a 6-basis span
        out.append(Y + 1e-3 * rng.standard_normal(Y.shape))
    return out
