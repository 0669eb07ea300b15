"""Fitted constants of the covariance and the confidence (``verify``), and how they were made.

Fitted on the synthetic worlds only and checked, unchanged, on the real sets; the command,
the data and the figures are in the engine README ("Covariance", "Confidence") and in
``bench/results/calibration/``:

    python bench/calibrate_fit.py DUMPS... --out bench/results/calibration

(the dumps from ``bench/calibrate_dump.py``, one per query set; the exact list is in
``bench/results/calibration/command.txt``).
"""
from __future__ import annotations

#: the confidence is P(camera centre within CORRECT_M and rotation within CORRECT_DEG)
CORRECT_M = 0.25
CORRECT_DEG = 5.0

#: covariance: image cells (finest-level pixels) within which dense residuals are treated as
#: one observation: the score terms of points closer than this are correlated (mean cosine
#: 0.19 at 0-2 px, 0.035 at 8-16 px, 0.013 at 16-32 px on the small world; 0.08 at 16-32 px,
#: 0.05 at 32-64 px on 7-Scenes)
COV_CELL_PX = 32.0
#: ... and the error common to the whole view (which the spread of the residuals cannot show):
#: rho / (1 - rho) of the per-cell pixel variance the residuals imply, rho the correlation of
#: the cells' errors (here 0.083; effective number of independent cells G / (1 + (G-1) rho)),
#: fitted for a mean NEES of 6 over the right poses the engine localized on the synthetic
#: worlds (small seeds 0-3, office seed 0), with each map's pose noise added (``map build``'s
#: pose check, as the engine adds it; 0.2081 before it); the real sets only check it
COV_COMMON_RATIO = 0.0906
#: the former whole-view term, a constant floor of 0.1086 px (finest level): the confidence's
#: ``log_sigma_t`` (``verify.verdict_features``) was fitted with the covariance of that
#: model, and keeps it, so that the confidence and the verdict do not change
CONFIDENCE_COV_FLOOR_PX = 0.1086

#: logistic model of the confidence on ``verify.verdict_features``, fitted on the chosen
#: poses of the synthetic queries (``agree`` carries no weight: agreeing PnP poses are merged
#: before alignment, so it was 0 in every fit sample)
CONFIDENCE_BIAS = -39.1671
CONFIDENCE_WEIGHTS = {"support": 6.0341, "log_inliers": 4.0474, "margin": 3.8368,
                      "log_sigma_t": -4.4621}
#: ... and of the dense evidence alone (the engine run without keypoints), same samples
DENSE_CONFIDENCE_BIAS = -17.8888
DENSE_CONFIDENCE_WEIGHTS = {"support": 11.0113, "margin": 4.3997, "log_sigma_t": -2.5404}
#: default acceptance: the lowest threshold (in steps of 0.01) at which every query set of the
#: benchmarks has <= 0.5 % wrong among its localized poses (off by more than CORRECT_M or
#: CORRECT_DEG): tum-fr1-rpy, 7-Scenes-50, office-moving, office seed 1 and seed 0 off the
#: scout path, with the rival scan of ``hypotheses.RetrievedPnP`` (server/engine/README.md,
#: "Aliases") and the verdict's ambiguity test (``verify.ambiguous_rival``, 2026-12-18: of the
#: corridor aliases that were each the one wrong pose of their set at 0.90, office-moving 000267
#: is ambiguous now and office seed 1 000138 right with ``pipeline.ALIGN_REFERENCES`` 3), plus
#: a margin: the rule gives 0.64, 0.002 above an office off-path pose 0.92 m off (000074,
#: 0.638); 0.70 keeps 0.06 from it for one right pose of office seed 1
#: (bench/results/i13-s14-ambiguity). Formerly 0.90 (a 35 cm pose of office
#: seed 1 at 0.893, 000208: 0.923 with ``pipeline.ALIGN_REFERENCES`` 3, 1 wrong of 280 at
#: 0.70, 0.36 %), 0.87, and 0.607 (the rule on the synthetic fit queries alone).
MIN_CONFIDENCE = 0.70
