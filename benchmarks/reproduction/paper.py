"""The paper's claims this grid can test, and its reported numbers (Tables 2-4)."""

from __future__ import annotations

#: the paper's claims (section 5) that this grid can test; who learns faster is the mean over a run's curve
CLAIMS = [
    ("CCFPG > CCFPG w/o attention (Table 2)", "PredatorPrey-6", "ccfpg", "ccfpg-concat", "final"),
    ("CCFPG w/o attention > FACMAC (Table 2)", "PredatorPrey-6", "ccfpg-concat", "facmac", "final"),
    ("CCFPG > FACMAC (Table 2)", "PredatorPrey-6", "ccfpg", "facmac", "final"),
    ("CCFPG learns faster than FACMAC before 1M steps (Figure 5)", "MultiAgentHalfCheetah-2x3", "ccfpg", "facmac",
     "auc", 1_000_000),
    ("CCFPG learns faster than CCFPG w/o attention before 1M steps (Figure 5)", "MultiAgentHalfCheetah-2x3", "ccfpg",
     "ccfpg-concat", "auc", 1_000_000),
    ("CCFPG > FACMAC (Table 3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "facmac", "final"),
    ("CCFPG > FACMAC, 486 vs 72 (Table 3)", "MultiAgentHalfCheetah-6x1", "ccfpg", "facmac", "final"),
    ("CCFPG > CCFPG w/o attention (Table 3)", "MultiAgentHalfCheetah-6x1", "ccfpg", "ccfpg-concat", "final"),
    ("CCFPG > G2ANet (Table 2)", "PredatorPrey-6", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 2)", "PredatorPrey-6", "ccfpg", "fcmnet", "final"),
    ("CCFPG > G2ANet (Table 3, 2x3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 3, 2x3)", "MultiAgentHalfCheetah-2x3", "ccfpg", "fcmnet", "final"),
    ("CCFPG > G2ANet (Table 3, 6x1)", "MultiAgentHalfCheetah-6x1", "ccfpg", "g2anet", "final"),
    ("CCFPG > FCMNet (Table 3, 6x1)", "MultiAgentHalfCheetah-6x1", "ccfpg", "fcmnet", "final"),
]  # fmt: skip


#: section 5.3 on CCFPG's message dimension D (the sweep's runs are labelled by D). Figure 8: on
#: HalfCheetah a large D gives lower, unstable returns. Figure 7: on predator-prey CCFPG does as well
#: with a low D as with a high one, so there the paper expects "D = 6 > D = 1" not to be supported.
SWEEP_CLAIMS = [
    ("a large D does worse (Figure 8): D = 1 > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=1)", "ccfpg (D=6)"),
    ("a large D does worse (Figure 8): D = 2 > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=2)", "ccfpg (D=6)"),
    ("a large D does worse (Figure 8): D = 3 (preset) > D = 6", "MultiAgentHalfCheetah-2x3", "ccfpg (D=3)",
     "ccfpg (D=6)"),
    ("D = 6 > D = 1 (Figure 7: similar, the paper expects no support)", "PredatorPrey-6", "ccfpg (D=6)",
     "ccfpg (D=1)"),
    ("D = 6 > D = 2 (preset; Figure 7: similar, the paper expects no support)", "PredatorPrey-6", "ccfpg (D=6)",
     "ccfpg (D=2)"),
]  # fmt: skip


#: Tables 2 and 3 (mean ± standard error over 9 seeds at 3M / 1.5M steps) and Table 4 (bootstrap mean)
PAPER = {
    ("PredatorPrey-6", "facmac"): (211.58, 40.79, 140),
    ("PredatorPrey-6", "ccfpg-concat"): (241.56, 46.47, 160),
    ("PredatorPrey-6", "ccfpg"): (256.17, 40.29, 176),
    ("MultiAgentHalfCheetah-2x3", "facmac"): (3049.05, 728.11, 2274),
    ("MultiAgentHalfCheetah-2x3", "ccfpg-concat"): (3122.09, 186.62, 2082),
    ("MultiAgentHalfCheetah-2x3", "ccfpg"): (3147.42, 313.99, 2433),
    ("MultiAgentHalfCheetah-6x1", "facmac"): (72.37, 129.53, 45),
    ("MultiAgentHalfCheetah-6x1", "ccfpg-concat"): (275.97, 228.49, 135),
    ("MultiAgentHalfCheetah-6x1", "ccfpg"): (486.46, 558.32, 281),
    ("PredatorPrey-6", "g2anet"): (7.27, 2.64, 11),
    ("MultiAgentHalfCheetah-2x3", "g2anet"): (831.64, 536.04, 749),
    ("MultiAgentHalfCheetah-6x1", "g2anet"): (-73.65, 79.58, -64),
    ("PredatorPrey-6", "fcmnet"): (9.40, 0.65, 9),
    ("MultiAgentHalfCheetah-2x3", "fcmnet"): (-630.77, 87.24, -605),
    ("MultiAgentHalfCheetah-6x1", "fcmnet"): (-681.02, 171.68, -611),
}
