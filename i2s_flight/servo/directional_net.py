"""RTVS' directional network and its Adam optimiser, in numpy with hand-written backprop.

The network (Katara, Harish et al., RTVS, IROS'21) maps noise samples to candidate actions::

    x ~ N(mu, sigma) (S x 6)  ->  Linear(6, 512) - ReLU - Dropout(p)
                              ->  Linear(512, 256) - ReLU - Dropout(p)
                              ->  Linear(256, n) - sigmoid  ->  a = 2 * sigmoid - 1  (S x n)

and is trained online, a few Adam steps per control step, on a loss that is a quadratic form
in each action: ``loss_i = H^2 a_i^T G a_i - 2 H a_i^T b + c`` with ``G = A^T A``, ``b = A^T f``,
``c = f^T f`` for the model ``A a ~ f`` over all sampled pixels (see :mod:`rtvs`). The loss
of one sample therefore costs O(n^2), whatever the number of pixels.

No torch: a companion computer may not have it. Weights are float32 (PyTorch's default and
its default init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights and biases); dropout is
inverted (kept units scaled by 1/(1-p)), as ``torch.nn.Dropout``; Adam follows
``torch.optim.Adam`` (bias-corrected, ``eps`` added to the square root).
"""

from __future__ import annotations

import contextlib
import ctypes
from collections.abc import Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

NOISE_DIM = 6

# numpy's OpenBLAS entry points, newest wheels first (scipy-openblas, 64-bit ints).
_BLAS_THREAD_SYMBOLS = (
    ("scipy_openblas_set_num_threads64_", "scipy_openblas_get_num_threads64_"),
    ("scipy_openblas_set_num_threads", "scipy_openblas_get_num_threads"),
    ("openblas_set_num_threads64_", "openblas_get_num_threads64_"),
    ("openblas_set_num_threads", "openblas_get_num_threads"),
)
_blas_api: tuple[object, object] | None | bool = False  # False: not looked up yet


def _find_blas_api() -> tuple[object, object] | None:
    """(set, get) of the OpenBLAS that numpy loaded, from /proc/self/maps; None if not found."""
    global _blas_api
    if _blas_api is not False:
        return _blas_api  # type: ignore[return-value]
    _blas_api = None
    try:
        with open("/proc/self/maps") as fh:
            paths = sorted({ln.split()[-1] for ln in fh if "openblas" in ln and ".so" in ln})
    except OSError:
        return None
    for path in paths:
        try:
            lib = ctypes.CDLL(path)  # already loaded by numpy: the same library
        except OSError:
            continue
        for set_name, get_name in _BLAS_THREAD_SYMBOLS:
            if hasattr(lib, set_name) and hasattr(lib, get_name):
                setter, getter = getattr(lib, set_name), getattr(lib, get_name)
                setter.argtypes, setter.restype = [ctypes.c_int], None
                getter.argtypes, getter.restype = [], ctypes.c_int
                _blas_api = (setter, getter)
                return _blas_api
    return None


@contextlib.contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Run the block with numpy's OpenBLAS limited to ``n`` threads, then restore the count.

    The network's products are tiny (16 x 512 x 256): with the default thread pool, a busy
    2-core machine made one Adam iteration 16-19 ms instead of 1.4-1.7 ms single-threaded
    (threads spin-waiting on each other). Best effort: a no-op where OpenBLAS is not found
    (another BLAS, not Linux) or ``n`` is None.
    """
    api = _find_blas_api() if n is not None else None
    if api is None or n is None:
        yield
        return
    setter, getter = api
    before = int(getter())  # type: ignore[operator]
    if before <= n:
        yield
        return
    setter(n)  # type: ignore[operator]
    try:
        yield
    finally:
        setter(before)  # type: ignore[operator]


class ForwardCache(NamedTuple):
    """What :meth:`DirectionalNet.backward` needs from the forward pass."""

    x: np.ndarray
    h1: np.ndarray
    h2: np.ndarray
    s: np.ndarray
    m1: np.ndarray | None
    m2: np.ndarray | None


@dataclass(frozen=True)
class QuadraticLoss:
    """``loss(a) = h^2 a^T G a - 2 h a^T b + c`` for each row a of an (S, n) batch."""

    G: np.ndarray  # (n, n), symmetric positive semi-definite
    b: np.ndarray  # (n,)
    c: float
    h: float  # the horizon

    def __call__(self, a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=np.float64)
        return (
            (self.h * self.h) * np.einsum("si,ij,sj->s", a, self.G, a)
            - 2.0 * self.h * (a @ self.b)
            + self.c
        )

    def grad(self, a: np.ndarray) -> np.ndarray:
        """d loss_s / d a_s for each row (S, n)."""
        a = np.asarray(a, dtype=np.float64)
        return 2.0 * (self.h * self.h) * (a @ self.G) - 2.0 * self.h * self.b[None, :]


class DirectionalNet:
    """The RTVS network with its parameters in one flat float32 vector (for a fast Adam)."""

    def __init__(
        self,
        n_out: int,
        rng: np.random.Generator,
        hidden: tuple[int, int] = (512, 256),
        dropout: float = 0.6,
    ) -> None:
        if n_out < 1:
            raise ValueError(f"DirectionalNet.n_out: expected >= 1, got {n_out}")
        if not 0.0 <= dropout < 1.0:
            raise ValueError(f"DirectionalNet.dropout: expected in [0, 1), got {dropout}")
        if len(hidden) != 2 or min(hidden) < 1:
            raise ValueError(f"DirectionalNet.hidden: expected two positive sizes, got {hidden}")
        self.n_out, self.dropout, self.hidden = n_out, float(dropout), hidden
        h1, h2 = hidden
        shapes = [
            ("W1", (NOISE_DIM, h1)),
            ("b1", (h1,)),
            ("W2", (h1, h2)),
            ("b2", (h2,)),
            ("W3", (h2, n_out)),
            ("b3", (n_out,)),
        ]
        sizes = [int(np.prod(s)) for _, s in shapes]
        self.theta = np.empty(sum(sizes), dtype=np.float32)
        self.grad = np.zeros_like(self.theta)
        self._p: dict[str, np.ndarray] = {}
        self._g: dict[str, np.ndarray] = {}
        off = 0
        for (name, shape), size in zip(shapes, sizes, strict=True):
            self._p[name] = self.theta[off : off + size].reshape(shape)
            self._g[name] = self.grad[off : off + size].reshape(shape)
            off += size
        fan_in = {"W1": NOISE_DIM, "b1": NOISE_DIM, "W2": h1, "b2": h1, "W3": h2, "b3": h2}
        for name, arr in self._p.items():
            bound = 1.0 / np.sqrt(fan_in[name])
            arr[...] = rng.uniform(-bound, bound, size=arr.shape).astype(np.float32)

    @property
    def n_params(self) -> int:
        return int(self.theta.size)

    def _masks(
        self, n: int, rng: np.random.Generator | None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        if rng is None or self.dropout == 0.0:
            return None, None
        keep = np.float32(1.0 / (1.0 - self.dropout))
        h1, h2 = self.hidden
        m1 = (rng.random((n, h1), dtype=np.float32) >= self.dropout) * keep
        m2 = (rng.random((n, h2), dtype=np.float32) >= self.dropout) * keep
        return m1, m2

    def forward(
        self, x: np.ndarray, rng: np.random.Generator | None = None
    ) -> tuple[np.ndarray, ForwardCache]:
        """Actions ``a`` (S, n) in (-1, 1) and a cache for :meth:`backward`.

        ``rng`` draws the dropout masks (training mode); ``None`` runs without dropout.
        """
        p = self._p
        x = np.asarray(x, dtype=np.float32)
        m1, m2 = self._masks(x.shape[0], rng)
        z1 = x @ p["W1"] + p["b1"]
        h1 = np.maximum(z1, 0.0)
        if m1 is not None:
            h1 *= m1
        z2 = h1 @ p["W2"] + p["b2"]
        h2 = np.maximum(z2, 0.0)
        if m2 is not None:
            h2 *= m2
        z3 = h2 @ p["W3"] + p["b3"]
        s = 1.0 / (1.0 + np.exp(-z3.astype(np.float64)))
        a = 2.0 * s - 1.0
        # h1 / h2 are zero exactly where the ReLU or the mask is: their sign gives the gate.
        return a, ForwardCache(x, h1, h2, s, m1, m2)

    def backward(self, grad_a: np.ndarray, cache: ForwardCache) -> None:
        """Fill :attr:`grad` with d(sum_s loss_s)/d theta, given d loss_s / d a_s (S, n)."""
        x, h1, h2, s, m1, m2 = cache
        p, g = self._p, self._g
        gz3 = (np.asarray(grad_a, dtype=np.float64) * (2.0 * s * (1.0 - s))).astype(np.float32)
        g["W3"][...] = h2.T @ gz3
        g["b3"][...] = gz3.sum(axis=0)
        gz2 = gz3 @ p["W3"].T
        gz2 *= m2 if m2 is not None else np.float32(1.0)
        gz2 *= h2 > 0  # ReLU gate (h2 > 0 iff z2 > 0 and kept)
        g["W2"][...] = h1.T @ gz2
        g["b2"][...] = gz2.sum(axis=0)
        gz1 = (p["W2"] @ gz2.T).T  # = gz2 @ W2^T; twice as fast in this order
        gz1 *= m1 if m1 is not None else np.float32(1.0)
        gz1 *= h1 > 0
        g["W1"][...] = x.T @ gz1
        g["b1"][...] = gz1.sum(axis=0)


def exact_minimiser(loss: QuadraticLoss) -> np.ndarray:
    """The quadratic's minimiser ``G a = b / h``, kept in the network's action box
    ``|a_i| <= 1`` along its own direction (a clip per axis would turn it): what the
    network's training converges to (RTVS ``selection="lsq"``)."""
    try:
        a = np.linalg.lstsq(loss.G, loss.b / loss.h, rcond=None)[0]
    except np.linalg.LinAlgError:
        a = np.zeros(loss.b.shape[0])
    a = np.where(np.isfinite(a), a, 0.0)
    return np.asarray(a / max(1.0, float(np.max(np.abs(a))) if a.size else 1.0))


class Adam:
    """``torch.optim.Adam`` on one flat parameter vector (no weight decay, no amsgrad)."""

    def __init__(
        self,
        theta: np.ndarray,
        lr: float = 0.005,
        betas: tuple[float, float] = (0.93, 0.999),
        eps: float = 1e-8,
    ) -> None:
        if not (np.isfinite(lr) and lr > 0):
            raise ValueError(f"Adam.lr: expected finite and > 0, got {lr}")
        if not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"Adam.betas: expected each in [0, 1), got {betas}")
        self.theta = theta
        self.lr, self.betas, self.eps = float(lr), betas, float(eps)
        self.m = np.zeros_like(theta)
        self.v = np.zeros_like(theta)
        self.t = 0
        self._tmp = np.empty_like(theta)

    def step(self, grad: np.ndarray) -> None:
        b1, b2 = self.betas
        self.t += 1
        tmp = self._tmp
        # m += (1 - b1) (g - m);  v += (1 - b2) (g^2 - v)
        np.subtract(grad, self.m, out=tmp)
        tmp *= np.float32(1.0 - b1)
        self.m += tmp
        np.multiply(grad, grad, out=tmp)
        tmp -= self.v
        tmp *= np.float32(1.0 - b2)
        self.v += tmp
        # theta -= lr / bc1 * m / (sqrt(v / bc2) + eps)
        #        = (lr sqrt(bc2) / bc1) * m / (sqrt(v) + eps sqrt(bc2))
        sbc2 = float(np.sqrt(1.0 - b2**self.t))
        bc1 = 1.0 - b1**self.t
        np.sqrt(self.v, out=tmp)
        tmp += np.float32(self.eps * sbc2)
        np.divide(self.m, tmp, out=tmp)
        tmp *= np.float32(self.lr * sbc2 / bc1)
        self.theta -= tmp
