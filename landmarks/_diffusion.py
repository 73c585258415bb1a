"""Perona-Malik anisotropic diffusion (thesis section 2.1 step 3 and section 2.2.2, reference [56]).

Vectorised: every iteration is a handful of whole-array numpy operations on float32, no per-pixel
Python loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._validate import check_map

__all__ = ["DiffusionParams", "anisotropic_diffusion"]


@dataclass(frozen=True)
class DiffusionParams:
    """Parameters of Perona-Malik diffusion. The thesis gives no values (it cites [56]); ours are below.

    Attributes
    ----------
    iterations : int
        Number of explicit time steps (count). 0 disables diffusion. Default 5: enough to flatten bark
        speckle of a few pixels on a 640x480 frame while keeping the stage inside its time budget.
    step : float
        Time step lambda (dimensionless); <= 0.25 for stability of the 4-neighbour scheme [56].
    kappa : float or None
        Edge-stopping constant K in units of the map (the map is in [0, 1] here). ``None`` (default)
        estimates it once per call as the ``kappa_quantile`` quantile of the absolute gradient, the
        "noise estimator" that Perona and Malik [56] recommend (after Canny).
    kappa_quantile : float
        Quantile (0-1) of |grad| used when ``kappa`` is None. Default 0.9 as in [56].
    conduction : str
        ``"quadratic"``: g = 1 / (1 + (|grad| / K)^2) (default; Perona-Malik's second function, it
        favours wide regions and needs no exp), or ``"exponential"``: g = exp(-(|grad| / K)^2).
    """

    iterations: int = 5
    step: float = 0.2
    kappa: float | None = None
    kappa_quantile: float = 0.9
    conduction: str = "quadratic"

    def __post_init__(self):
        if not isinstance(self.iterations, (int, np.integer)) or self.iterations < 0:
            raise ValueError(f"iterations must be an integer >= 0; got {self.iterations!r}.")
        if not (0.0 < self.step <= 0.25):
            raise ValueError(f"step must be in (0, 0.25] for a stable scheme; got {self.step!r}.")
        if self.kappa is not None and not self.kappa > 0:
            raise ValueError(f"kappa must be > 0 or None (automatic); got {self.kappa!r}.")
        if not (0.0 < self.kappa_quantile < 1.0):
            raise ValueError(f"kappa_quantile must be in (0, 1); got {self.kappa_quantile!r}.")
        if self.conduction not in ("quadratic", "exponential"):
            raise ValueError(f"conduction must be 'quadratic' or 'exponential'; got {self.conduction!r}.")


def _auto_kappa(u: np.ndarray, q: float) -> float:
    # Gradient magnitude on a subsampled grid: the quantile needs no more than ~20k samples.
    s = max(1, int(np.sqrt(u.size / 20000.0)))
    v = u[::s, ::s]
    gx = np.abs(np.diff(v, axis=1)).ravel()
    gy = np.abs(np.diff(v, axis=0)).ravel()
    g = np.concatenate([gx, gy])
    k = float(np.quantile(g, q)) if g.size else 0.0
    return k if k > 1e-6 else 1e-3


_STRIP_ROWS = 64  # rows per strip of anisotropic_diffusion


def anisotropic_diffusion(image_map: np.ndarray, params: DiffusionParams = DiffusionParams()) -> np.ndarray:
    """Smooth a single-channel map with Perona-Malik anisotropic diffusion.

    Parameters
    ----------
    image_map : numpy.ndarray
        ``(H, W)`` real map (here the intensity image or the colour distance map, values in [0, 1]).
    params : DiffusionParams
        Number of iterations, time step, edge-stopping constant and conduction function.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 diffused map.

    Notes
    -----
    Explicit 4-neighbour scheme of Perona and Malik [56]:

    1. K = ``params.kappa`` or the 90 % quantile of |grad I| of the input (computed once).
    2. For t = 1..iterations: nabla_N,S,E,W I = differences to the four neighbours (zero flux at
       the border), c_d = g(|nabla_d I|), I <- I + lambda * sum_d c_d nabla_d I.

    References
    ----------
    [56] P. Perona and J. Malik, "Scale-space and edge detection using anisotropic diffusion",
    IEEE PAMI 12(7), 1990. Thesis sections 2.1 (step 3) and 2.2.2.
    """
    if not isinstance(params, DiffusionParams):
        raise TypeError(f"params must be a DiffusionParams; got {type(params).__name__}.")
    u = np.array(check_map(image_map, "image_map"), dtype=np.float32, copy=True)
    if params.iterations == 0:
        return u
    kappa = params.kappa if params.kappa is not None else _auto_kappa(u, params.kappa_quantile)
    lam = float(params.step)
    a = np.float32(1.0 / (lam * kappa * kappa))
    b = np.float32(1.0 / lam)
    h, w = u.shape
    quadratic = params.conduction == "quadratic"
    R = _STRIP_ROWS
    dx = np.empty((R, w - 1), np.float32)  # I(u+1) - I(u): flux between horizontal neighbours
    cx = np.empty_like(dx)
    dy = np.empty((R, w), np.float32)
    cy = np.empty_like(dy)
    prev = np.empty(w, np.float32)  # the last vertical flux of the strip above

    def flux(d, c):
        np.multiply(d, d, out=c)
        if quadratic:
            # lambda * g * nabla I with g = 1 / (1 + (|nabla I| / K)^2), [56] Eq. (13):
            # = nabla I / (1 / lambda + nabla I^2 / (lambda K^2))
            c *= a
            c += b
            np.divide(d, c, out=c)
        else:
            # lambda * exp(-(|nabla I| / K)^2) * nabla I, [56] Eq. (12)
            c *= np.float32(-lam * a)
            np.exp(c, out=c)
            c *= d
            c *= np.float32(lam)

    for _ in range(params.iterations):
        # strips of R rows (the temporaries stay in the cache): fluxes from the values before this
        # iteration, then I += lambda (c_E nabla_E + c_W nabla_W + c_S nabla_S + c_N nabla_N) in that
        # order for every pixel; zero flux at the borders
        for r0 in range(0, h, R):
            r1 = min(r0 + R, h)
            n = r1 - r0
            ny = min(r1, h - 1) - r0  # vertical fluxes between rows r0 + i and r0 + i + 1, i < ny
            if w > 1:
                np.subtract(u[r0:r1, 1:], u[r0:r1, :-1], out=dx[:n])
                flux(dx[:n], cx[:n])
            if ny > 0:
                np.subtract(u[r0 + 1:r0 + 1 + ny], u[r0:r0 + ny], out=dy[:ny])
                flux(dy[:ny], cy[:ny])
            blk = u[r0:r1]
            if w > 1:
                blk[:, :-1] += cx[:n]
                blk[:, 1:] -= cx[:n]
            if ny > 0:
                blk[:ny] += cy[:ny]
            if r0 > 0:
                blk[0] -= prev
            if n > 1:
                blk[1:n] -= cy[:n - 1]
            if ny > 0:
                prev[:] = cy[ny - 1]
    return u
