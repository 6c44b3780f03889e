"""exp and log from IEEE 754 basic operations only, so that every CPU computes the same bits
(docs/design.md, "Determinism across machines").

numpy picks a kernel for `exp`, `log` and `logaddexp` by the CPU it runs on (AVX-512, AVX2 or
the baseline), and the C library picks variants of its own; they differ in the last bit. Every
value that decides an action or is recorded goes through this module instead. Its functions use
only +, -, *, /, comparisons, `rint` and the exact bit operations that build and split powers of
two, each of which IEEE 754 defines to one correctly rounded (or exact) result, evaluated in a
fixed order with no fused multiply-add: the same bits on any x86-64 or ARM CPU, any OS and any
C library that the pinned numpy runs on.

The algorithms are fdlibm's (Sun Microsystems, 1993; the basis of most C libraries): argument
reduction by k ln 2 with ln 2 split in two, and its minimax polynomials. Both are accurate to
under one unit in the last place over the ranges used here (tests/test_ieeemath.py measures it
against the correctly rounded value).
"""

from __future__ import annotations

import os
import platform  # (numpy imports it already: free)

import numpy as np
from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__

MATH_VERSION = "ieee-1"
"""Names the arithmetic a recording's decisions were computed with (its `platform` metadata):
this module's. Recordings without it were made with numpy's own exp and log (`NUMPY_MATH`)."""
NUMPY_MATH = "numpy"

_LN2_HI = 6.93147180369123816490e-01  # ln 2, upper part: its low 32 bits are zero, so k * LN2_HI is exact
_LN2_LO = 1.90821492927058770002e-10  # ln 2 - LN2_HI
_INV_LN2 = 1.44269504088896338700e00
_EXP_P = (1.66666666666666019037e-01, -2.77777777770155933842e-03, 6.61375632143793436117e-05,
          -1.65339022054652515390e-06, 4.13813679705723846039e-08)
_LOG_LG = (6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01,
           2.222219843214978396e-01, 1.818357216161805012e-01, 1.531383769920937332e-01,
           1.479819860511658591e-01)
_SQRT_HALF = 0.70710678118654752440
_EXP_MAX = 709.782712893383973096  # exp(x) overflows above this
_EXP_MIN = -745.2  # exp(x) rounds to 0 below this


def _pow2(k: np.ndarray) -> np.ndarray:
    """2.0 ** k for int64 k in [-1022, 1023], built from its bits (exact; k is used up); junk k gives junk."""
    k += 1023
    k <<= 52
    return k.view(np.float64)


def exp(x) -> np.ndarray:
    """e ** x per element (float64), NaN for NaN, 0 for -inf, inf for inf. Like np.exp it warns on
    overflow; unlike it, also on NaN (whose junk exponent it casts). No errstate: it costs per call."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:  # (in place needs arrays: ufuncs give 0-d arrays back as scalars)
        return exp(x.reshape(1))[0]
    # Clipped to where e ** x is 0 or inf anyway; NaN stays NaN through r (its k is junk). Written
    # in place where it can be: the ufunc calls on small arrays are what this costs.
    xc = np.minimum(np.maximum(x, _EXP_MIN - 1.0), _EXP_MAX + 1.0)
    k = xc * _INV_LN2
    np.rint(k, out=k)
    hi = k * _LN2_HI
    np.subtract(xc, hi, out=hi)  # hi = x - k ln2_hi (exact)
    lo = k * _LN2_LO
    r = hi - lo  # |r| <= ln2 / 2
    t = r * r
    p1, p2, p3, p4, p5 = _EXP_P
    c = t * p5
    for p in (p4, p3, p2, p1):
        c += p
        c *= t
    np.subtract(r, c, out=c)  # c = r - t (P1 + t (P2 + ...))
    d = 2.0 - c
    r *= c
    r /= d
    np.subtract(lo, r, out=r)
    r -= hi
    np.subtract(1.0, r, out=r)  # e ** r = 1 - ((lo - r c / (2 - c)) - hi), in [0.7, 1.42]
    # times 2 ** k in two halves: the first product is exact, the second rounds once (also into
    # the subnormals), so there is no double rounding whatever k is.
    k2 = k.astype(np.int64)
    k1 = k2 >> 1
    k2 -= k1
    r *= _pow2(k1)
    r *= _pow2(k2)
    return r


def log(x) -> np.ndarray:
    """Natural logarithm per element (float64) of positive normal numbers; -inf at 0, NaN below
    0 or for NaN, inf at inf. Subnormal inputs are not used here and are refused (ValueError)."""
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        if ((x > 0) & (x < np.finfo(np.float64).tiny)).any():
            raise ValueError("ieeemath.log of a subnormal number")
        ok = (x > 0) & (x < np.inf)
        m, e = np.frexp(np.where(ok, x, 1.0))  # exact: x = m * 2**e, m in [0.5, 1)
        low = m < _SQRT_HALF
        m = np.where(low, m * 2.0, m)  # exact; m in [sqrt(1/2), sqrt(2))
        dk = (e - low).astype(np.float64)
        f = m - 1.0  # exact (Sterbenz)
        s = f / (2.0 + f)
        z = s * s
        w = z * z
        l1, l2, l3, l4, l5, l6, l7 = _LOG_LG
        t1 = w * (l2 + w * (l4 + w * l6))
        t2 = z * (l1 + w * (l3 + w * (l5 + w * l7)))
        hfsq = 0.5 * f * f
        out = dk * _LN2_HI - ((hfsq - (s * (hfsq + (t2 + t1)) + dk * _LN2_LO)) - f)
        out = np.where(ok, out, np.where(x == 0, -np.inf, np.where(x == np.inf, np.inf, np.nan)))
        return out


def log1p(x) -> np.ndarray:
    """log(1 + x) per element for x >= 0 (float64), accurate also for tiny x."""
    x = np.asarray(x, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = 1.0 + x
        # log(u) plus the first-order correction for the rounding of 1 + x: (x - (u - 1)) / u,
        # where u - 1 is exact. Where u rounds to 1, log1p(x) = x to the last bit.
        corr = (x - (u - 1.0)) / u
        return np.where(u == 1.0, x, log(u) + corr)


def logaddexp0(y) -> np.ndarray:
    """log(1 + e ** y) = logaddexp(0, y) per element, without overflow."""
    y = np.asarray(y, dtype=np.float64)
    return np.maximum(y, 0.0) + log1p(exp(-np.abs(y)))


def norm_ppf(p: float) -> float:
    """The standard normal quantile at p in (0, 1) (Wichura's AS 241, as in Python's
    statistics.NormalDist.inv_cdf, with this module's log; sqrt is an IEEE basic operation)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"norm_ppf needs 0 < p < 1, got {p}")
    q = p - 0.5
    if abs(q) <= 0.425:
        r = 0.180625 - q * q
        num = (((((((2.5090809287301226727e+3 * r + 3.3430575583588128105e+4) * r + 6.7265770927008700853e+4) * r
                    + 4.5921953931549871457e+4) * r + 1.3731693765509461125e+4) * r + 1.9715909503065514427e+3) * r
                 + 1.3314166789178437745e+2) * r + 3.3871328727963666080e+0) * q
        den = (((((((5.2264952788528545610e+3 * r + 2.8729085735721942674e+4) * r + 3.9307895800092710610e+4) * r
                    + 2.1213794301586595867e+4) * r + 5.3941960214247511077e+3) * r + 6.8718700749205790830e+2) * r
                 + 4.2313330701600911252e+1) * r + 1.0)
        return num / den
    r = p if q <= 0.0 else 1.0 - p
    r = float(np.sqrt(-float(log(r))))
    if r <= 5.0:
        r = r - 1.6
        num = (((((((7.74545014278341407640e-4 * r + 2.27238449892691845833e-2) * r + 2.41780725177450611770e-1) * r
                    + 1.27045825245236838258e+0) * r + 3.64784832476320460504e+0) * r + 5.76949722146069140550e+0) * r
                 + 4.63033784615654529590e+0) * r + 1.42343711074968357734e+0)
        den = (((((((1.05075007164441684324e-9 * r + 5.47593808499534494600e-4) * r + 1.51986665636164571966e-2) * r
                    + 1.48103976427480074590e-1) * r + 6.89767334985100004550e-1) * r + 1.67638483018380384940e+0) * r
                 + 2.05319162663775882187e+0) * r + 1.0)
    else:
        r = r - 5.0
        num = (((((((2.01033439929228813265e-7 * r + 2.71155556874348757815e-5) * r + 1.24266094738807843860e-3) * r
                    + 2.65321895265761230930e-2) * r + 2.96560571828504891230e-1) * r + 1.78482653991729133580e+0) * r
                 + 5.46378491116411436990e+0) * r + 6.65790464350110377720e+0)
        den = (((((((2.04426310338993978564e-15 * r + 1.42151175831644588870e-7) * r + 1.84631831751005468180e-5) * r
                    + 7.86869131145613259100e-4) * r + 1.48753612908506148525e-2) * r + 1.36929880922735805310e-1) * r
                 + 5.99832206555887937690e-1) * r + 1.0)
    x = num / den
    return -x if q < 0.0 else x


# Where a computation runs: what a recording says of the machine it was made on, and what verify
# says of the machine it runs on.
SIMD_LEVELS = ("baseline", "X86_V3", "X86_V4")
"""numpy's dispatch levels on x86-64, lowest first: baseline kernels only, AVX2 + FMA, AVX-512."""


def simd() -> dict[str, list[str]]:
    """numpy's CPU dispatch here: the baseline it was built for, the dispatch targets this CPU
    offers and uses (`found`), and those it lacks or that NPY_DISABLE_CPU_FEATURES turned off."""
    return {"baseline": list(__cpu_baseline__), "found": [f for f in __cpu_dispatch__ if __cpu_features__.get(f)],
            "not_found": [f for f in __cpu_dispatch__ if not __cpu_features__.get(f)]}


def disable_above(level: str) -> str:
    """The NPY_DISABLE_CPU_FEATURES value that keeps numpy at `level` (one of SIMD_LEVELS) or below."""
    keep = {"baseline": 0, "X86_V3": 1, "X86_V4": 2}[level]
    groups = [("X86_V3",), ("X86_V4", "AVX512_ICL", "AVX512_SPR")][keep:]
    return " ".join(f for g in groups for f in g if f in __cpu_dispatch__)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("model name", "Model", "cpu model")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, str]:
    """Where this process computes: the math, numpy and its SIMD dispatch, the CPU, Python, the OS
    and the C library (a recording's `platform` metadata; all values strings, as MCAP wants)."""
    s = simd()
    libc = " ".join(v for v in platform.libc_ver() if v) or "unknown"
    return {"math": MATH_VERSION, "numpy": np.__version__, "numpy_simd_found": " ".join(s["found"]) or "none",
            "numpy_simd_not_found": " ".join(s["not_found"]) or "none", "numpy_simd_baseline": " ".join(s["baseline"]),
            "npy_disable_cpu_features": os.environ.get("NPY_DISABLE_CPU_FEATURES", ""),
            "cpu": _cpu_model(), "machine": platform.machine(), "python": platform.python_version(),
            "os": f"{platform.system()} {platform.release()}", "libc": libc}


def describe(m: dict[str, str]) -> str:
    """A machine record in one phrase, for people."""
    if not m:
        return "a machine it does not name (made before recordings named theirs)"
    simd_ = m.get("numpy_simd_found", "?")
    if simd_ == "none":
        simd_ = f"{m.get('numpy_simd_baseline', '?')} only"
    return (f"{m.get('cpu', '?')} ({m.get('machine', '?')}, numpy {m.get('numpy', '?')} with SIMD {simd_}), "
            f"Python {m.get('python', '?')}, {m.get('os', '?')}, {m.get('libc', '?')}, math {m.get('math', NUMPY_MATH)}")


def ulps(a, b) -> np.ndarray:
    """Units in the last place between two float64 arrays of the same sign (probabilities)."""
    a = np.ascontiguousarray(a, dtype=np.float64).view(np.int64)
    b = np.ascontiguousarray(b, dtype=np.float64).view(np.int64)
    return np.abs(a - b)
