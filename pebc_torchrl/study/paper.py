"""The paper's published numbers, to set beside the toy study's (facts to compare with, nothing else).

Sources, all from the paper (CVPR 2026 Findings, "Pseudo-Expert Regularized Offline RL for End-to-End
Autonomous Driving"): Table 1 (main results), Table 2 (BC weight alpha), Table 3 (reward components),
Table 4 (behaviour policy) and the appendix table of the 22 behaviour mixtures M1-M22. Tables 1-4 print
CR, RC, SRC and JSR in percent; the appendix prints them as fractions. ``PAPER_TABLES`` keeps each number
as the paper prints it; ``PERCENT`` names the columns printed in percent. "jerk" in Tables 2-4 is one
number per row: it equals the mean of the longitudinal and lateral jerk of the same model where the
paper prints both (alpha = 0.1: (0.75 + 0.27) / 2 = 0.51 in Table 1; M2: (0.636 + 0.158) / 2 = 0.40).
"""

from __future__ import annotations

PERCENT = ("CR_gen", "RC_gen", "CR_safe", "SRC", "JSR")

# Table 1: paper row -> (our main-table row or None, {column: value as printed})
TABLE1 = {
    "UniAD": (None, dict(CR_gen=61.3, RC_gen=57.4, jerk_lon=0.33, jerk_lat=0.21, CR_safe=83.0, SRC=9.8, JSR=6.6)),
    "VAD": (
        "IL regression (VAD-like)",
        dict(CR_gen=67.2, RC_gen=55.8, jerk_lon=0.28, jerk_lat=0.19, CR_safe=83.1, SRC=11.4, JSR=9.4),
    ),
    "SparseDrive": (None, dict(CR_gen=81.8, RC_gen=54.1, jerk_lon=0.60, jerk_lat=0.33, CR_safe=90.6, SRC=5.1, JSR=1.7)),
    "VADv2": (
        "IL classification (VADv2-like)",
        dict(CR_gen=73.0, RC_gen=34.1, jerk_lon=0.45, jerk_lat=0.28, CR_safe=65.9, SRC=11.6, JSR=9.2),
    ),
    "VADv2 (w/ Expert BC)": (
        "IL + expert BC*",
        dict(CR_gen=66.4, RC_gen=31.8, jerk_lon=0.84, jerk_lat=0.28, CR_safe=38.2, SRC=19.6, JSR=20.8),
    ),
    "VADv2 (w/ std. BC)": (
        "offline RL + standard BC*",
        dict(CR_gen=69.3, RC_gen=16.0, jerk_lon=1.17, jerk_lat=0.38, CR_safe=17.9, SRC=13.1, JSR=25.2),
    ),
    "VADv2* (w/ Expert BC)": (
        "PEBC*",
        dict(CR_gen=51.1, RC_gen=52.8, jerk_lon=0.75, jerk_lat=0.27, CR_safe=29.9, SRC=37.0, JSR=34.3),
    ),
    "VADv2† (w/ Expert BC)": (
        "PEBC†",
        dict(CR_gen=35.8, RC_gen=72.0, jerk_lon=0.47, jerk_lat=0.23, CR_safe=74.7, SRC=18.2, JSR=16.3),
    ),
}
TABLE1_COLUMNS = ("CR_gen", "RC_gen", "jerk_lon", "jerk_lat", "CR_safe", "SRC", "JSR")
NO_COUNTERPART = ("UniAD and SparseDrive (other IL architectures: the toy has one IL network per output type)",)
ONLY_HERE = ("DiscreteCQL fixed*", "DiscreteCQL stock*", "DiscreteIQL*")

# Tables 2-4: our label -> {column: value as printed}; columns RC_gen, CR_safe (percent), SRC (percent), jerk
ABLATION_COLUMNS = ("RC_gen", "CR_safe", "SRC", "jerk")
TABLE2 = {  # alpha; * data, w_imitation 0.1, C_event -10
    "alpha=0": dict(RC_gen=21.6, CR_safe=87.3, SRC=2.7, jerk=1.67),
    "alpha=0.1": dict(RC_gen=52.8, CR_safe=29.9, SRC=37.0, jerk=0.51),
    "alpha=0.2": dict(RC_gen=46.5, CR_safe=28.1, SRC=33.5, jerk=0.40),
    "alpha=0.4": dict(RC_gen=55.3, CR_safe=35.9, SRC=35.4, jerk=0.38),
    "alpha=1": dict(RC_gen=45.6, CR_safe=48.8, SRC=23.3, jerk=0.34),
}
TABLE3 = {  # (w_imitation, C_event); * data, alpha 0.2
    "w_imitation=0, C_event=-10": dict(RC_gen=26.5, CR_safe=33.0, SRC=17.7, jerk=0.53),
    "w_imitation=0.1, C_event=-5": dict(RC_gen=43.7, CR_safe=46.2, SRC=23.5, jerk=0.34),
    "w_imitation=0.1, C_event=-10": dict(RC_gen=46.5, CR_safe=28.1, SRC=33.5, jerk=0.40),
    "w_imitation=0.1, C_event=-20": dict(RC_gen=34.5, CR_safe=37.2, SRC=21.7, jerk=0.45),
}
TABLE4 = {  # behaviour policy (its rows are mixtures of the appendix); alpha 0.2, w_imitation 0.1, C_event -10
    "M4": dict(RC_gen=40.7, CR_safe=45.0, SRC=22.4, jerk=0.49),
    "M5": dict(RC_gen=70.9, CR_safe=69.4, SRC=21.7, jerk=0.42),
    "M6": dict(RC_gen=67.0, CR_safe=74.2, SRC=17.3, jerk=0.72),
    "M3": dict(RC_gen=72.0, CR_safe=74.7, SRC=18.2, jerk=0.35),
    "M2": dict(RC_gen=46.5, CR_safe=28.1, SRC=33.5, jerk=0.40),
    "M10": dict(RC_gen=56.5, CR_safe=83.1, SRC=9.5, jerk=0.33),
}

# The appendix: id -> (behaviour policy as the paper names it, our mixture spec (None: the IL baseline), group,
# {CR_gen, RC_gen, jerk_lon, jerk_lat, CR_safe, SRC, JSR} as fractions, as printed)
GROUPS = ("VAD only", "including Random", "including VADv2", "IL baseline")


def _m(cr, rc, lon, lat, cr_safe, src, jsr) -> dict:
    return dict(CR_gen=cr, RC_gen=rc, jerk_lon=lon, jerk_lat=lat, CR_safe=cr_safe, SRC=src, JSR=jsr)


PAPER_MIXTURES = {
    "M1": (
        "VAD(0.2) + VAD(0.4) + Random 1:1:1",
        "vad:0.2=1,vad:0.4=1,random=1",
        "including Random",
        _m(0.438, 0.631, 0.54, 0.357, 0.695, 0.193, 0.171),
    ),
    "M2": (
        "VAD(0.2) + VAD(0.4) 1:1",
        "vad:0.2=1,vad:0.4=1",
        "VAD only",
        _m(0.511, 0.465, 0.636, 0.158, 0.281, 0.335, 0.352),
    ),
    "M3": (
        "VAD(0.2) + Random 1:1",
        "vad:0.2=1,random=1",
        "including Random",
        _m(0.358, 0.72, 0.466, 0.23, 0.747, 0.182, 0.163),
    ),
    "M4": ("VAD(0.2)", "vad:0.2=1", "VAD only", _m(0.584, 0.407, 0.619, 0.356, 0.45, 0.224, 0.229)),
    "M5": ("VAD(0.4)", "vad:0.4=1", "VAD only", _m(0.387, 0.709, 0.482, 0.363, 0.694, 0.217, 0.188)),
    "M6": ("Random", "random=1", "including Random", _m(0.453, 0.67, 0.7, 0.73, 0.742, 0.173, 0.141)),
    "M7": (
        "VAD(0.2) + VAD(0.4) + Random 5:5:2",
        "vad:0.2=5,vad:0.4=5,random=2",
        "including Random",
        _m(0.423, 0.606, 0.457, 0.248, 0.588, 0.25, 0.238),
    ),
    "M8": (
        "VAD(0.2) + VAD(0.4) + Random 5:6:1",
        "vad:0.2=5,vad:0.4=6,random=1",
        "including Random",
        _m(0.54, 0.467, 0.389, 0.2, 0.565, 0.203, 0.2),
    ),
    "M9": (
        "VAD(0.2) + Random 5:1",
        "vad:0.2=5,random=1",
        "including Random",
        _m(0.474, 0.609, 0.533, 0.322, 0.713, 0.175, 0.151),
    ),
    "M10": ("VADv2(0.2)", "vadv2:0.2=1", "including VADv2", _m(0.526, 0.565, 0.448, 0.202, 0.831, 0.095, 0.08)),
    "M11": (
        "VAD(0.1) + VAD(0.2) + VAD(0.4) 1:1:1",
        "vad:0.1=1,vad:0.2=1,vad:0.4=1",
        "VAD only",
        _m(0.547, 0.47, 0.55, 0.217, 0.512, 0.229, 0.221),
    ),
    "M12": (
        "VAD(0.1) + VAD(0.2) + VAD(0.4) + VADv2(0.2) 1:1:1:1",
        "vad:0.1=1,vad:0.2=1,vad:0.4=1,vadv2:0.2=1",
        "including VADv2",
        _m(0.438, 0.689, 0.58, 0.312, 0.658, 0.236, 0.192),
    ),
    "M13": (
        "VAD(0.1) + VAD(0.2) + VAD(0.4) + VADv2(0.1) + VADv2(0.2) + Random 1:1:1:1:1:1",
        "vad:0.1=1,vad:0.2=1,vad:0.4=1,vadv2:0.1=1,vadv2:0.2=1,random=1",
        "including VADv2",
        _m(0.365, 0.663, 0.695, 0.359, 0.593, 0.27, 0.258),
    ),
    "M14": (
        "VAD(0.1) + VAD(0.2) + VAD(0.4) + VADv2(0.1) + VADv2(0.2) + VADv2(0.4) 1:1:1:1:1:1",
        "vad:0.1=1,vad:0.2=1,vad:0.4=1,vadv2:0.1=1,vadv2:0.2=1,vadv2:0.4=1",
        "including VADv2",
        _m(0.38, 0.681, 0.747, 0.291, 0.586, 0.282, 0.257),
    ),
    "M15": (
        "VAD(0.1) + VAD(0.2) + VAD(0.4) + VADv2(0.1) 1:1:1:1",
        "vad:0.1=1,vad:0.2=1,vad:0.4=1,vadv2:0.1=1",
        "including VADv2",
        _m(0.372, 0.717, 0.472, 0.298, 0.691, 0.222, 0.194),
    ),
    "M16": (
        "VAD(0.2) + VAD(0.4) + VADv2(0.1) + VADv2(0.2) 1:1:1:1",
        "vad:0.2=1,vad:0.4=1,vadv2:0.1=1,vadv2:0.2=1",
        "including VADv2",
        _m(0.482, 0.624, 0.454, 0.257, 0.625, 0.234, 0.194),
    ),
    "M17": (
        "VAD(0.2) + VAD(0.4) + VADv2(0.1) 1:1:1",
        "vad:0.2=1,vad:0.4=1,vadv2:0.1=1",
        "including VADv2",
        _m(0.401, 0.693, 0.437, 0.243, 0.695, 0.211, 0.183),
    ),
    "M18": (
        "VAD(0.1) + VAD(0.2) 1:1",
        "vad:0.1=1,vad:0.2=1",
        "VAD only",
        _m(0.551, 0.423, 0.691, 0.288, 0.289, 0.301, 0.319),
    ),
    "M19": (
        "VAD(0.1) + VAD(0.2) + VADv2(0.1) 1:1:1",
        "vad:0.1=1,vad:0.2=1,vadv2:0.1=1",
        "including VADv2",
        _m(0.423, 0.65, 0.467, 0.203, 0.742, 0.168, 0.149),
    ),
    "M20": ("IL", None, "IL baseline", _m(0.73, 0.341, 0.45, 0.276, 0.659, 0.116, 0.092)),
    "M21": (
        "VAD(0.1) + VADv2(0.1) 1:1",
        "vad:0.1=1,vadv2:0.1=1",
        "including VADv2",
        _m(0.423, 0.699, 0.496, 0.285, 0.741, 0.181, 0.149),
    ),
    "M22": ("VAD(0.1)", "vad:0.1=1", "VAD only", _m(0.596, 0.367, 0.789, 0.357, 0.306, 0.255, 0.281)),
}
PAPER_MIXTURE_ALPHA = 0.2  # the appendix's (and Tables 3 and 4's) alpha; w_imitation 0.1 and C_event -10 throughout
IL_MIXTURE = "M20"  # the paper's IL baseline, our IL classification row
