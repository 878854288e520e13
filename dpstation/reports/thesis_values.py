"""Numbers printed in the thesis, for side-by-side comparison (never used to tune).

Table 7.1.1: ISE and ISO ratios of each strategy to the PID controller,
columns [x ISE, y ISE, psi ISE, tau_x ISO, tau_y ISO, tau_N ISO].
"""

from __future__ import annotations

TABLE_7_1_1: dict[str, dict[str, tuple[float, ...]]] = {
    "case1": {
        "AFF": (0.03932, 0.1466, 0.0749, 4.925, 1.900, 1.924),
        "AFF+CS": (0.05110, 0.1270, 0.0746, 4.901, 2.284, 1.984),
        "AFF+CS+CD": (0.0490, 0.1259, 0.07461, 4.918, 2.330, 1.987),
    },
    "case2": {
        "AFF": (0.2866, 0.03793, 0.02945, 1.234, 6.313, 3.107),
        "AFF+CS": (1.094, 0.1411, 0.02825, 9.917, 6.434, 3.156),
        "AFF+CS+CD": (0.3024, 0.1348, 0.02835, 3.204, 6.455, 3.145),
    },
    "case3": {
        "AFF": (0.05582, 0.09928, 0.04978, 1.317, 1.458, 2.944),
        "AFF+CS": (0.04814, 0.07967, 0.04920, 1.654, 1.715, 2.924),
        "AFF+CS+CD": (0.03794, 0.08040, 0.04947, 1.576, 1.750, 2.937),
    },
    "case4": {
        "AFF": (0.05353, 0.09988, 0.04957, 1.192, 1.228, 2.948),
        "AFF w/ error": (0.06261, 0.1001, 0.05029, 1.562, 1.439, 2.863),
    },
    "case5": {
        "AFF": (0.01076, 0.02449, 0.01535, 2.604, 1.333, 2.292),
        "AFF w/ error": (0.02051, 0.02717, 0.01597, 2.932, 1.496, 2.362),
    },
}

#: Thesis figure numbers of (deviations, thrust) per case, Section 7.1.
CASE_FIGURES = {
    "case1": ("7.1.3", "7.1.4"),
    "case2": ("7.1.5", "7.1.6"),
    "case3": ("7.1.7", "7.1.8"),
    "case4": ("7.1.9", "7.1.10"),
    "case5": ("7.1.11", "7.1.12"),
}

#: Tables 6.2.1, 6.3.1-6.3.3: ratios with/without wave filtering, columns
#: [x ISE, y ISE, psi ISE, max pos error, tau_x ISO, tau_y ISO, tau_N ISO].
CHAPTER6_TABLES: dict[str, dict[str, tuple[float, ...]]] = {
    "ch6_waves": {
        "pre-controller": (1.67, 1.40, 1.74, 1.26, 0.33, 0.29, 0.99),
        "post-controller": (1.71, 1.40, 1.59, 1.25, 0.28, 0.25, 0.73),
    },
    "ch6_moderate": {
        "pre-controller": (1.40, 1.40, 1.67, 1.13, 1.55, 1.50, 2.67),
        "post-controller": (1.67, 1.60, 1.73, 1.20, 1.44, 1.36, 1.86),
    },
    "ch6_moderate_selective": {
        "pre-controller": (0.99, 1.10, 1.03, 1.03, 0.77, 0.80, 1.03),
        "post-controller": (0.97, 1.10, 1.02, 1.03, 0.74, 0.79, 1.02),
    },
    "ch6_extreme": {
        "pre-controller": (0.97, 1.07, 1.02, 0.99, 0.95, 0.85, 1.02),
        "post-controller": (0.95, 1.07, 1.02, 0.98, 0.94, 0.84, 1.01),
    },
}
