"""The canonical constants of MorphoStyle's motion, model and wire: defined here once, imported everywhere.

Canonical motion is HumanML3D's: the 22-joint SMPL skeleton (``motion/skeleton.py``), y up, metres,
at 20 frames per second, described per frame by the 263 HumanML3D features (``motion/features.py``).
The model works on windows of 196 feature rows (the paper's T); a body is a 6-value Anny phenotype
vector beta (``motion/body/presets.py``). The stylisation strength alpha lies in [0, ALPHA_MAX]
(0 is exactly the plain reconstruction; the inference default is ``ALPHA_DEFAULT``).
This is a leaf module: every package may import it.
"""

from __future__ import annotations

FPS = 20.0  # frames per second of canonical motion, features and output frames
NUM_JOINTS = 22  # joints of the canonical (SMPL) skeleton
FEATURE_DIM = 263  # HumanML3D feature channels per frame
CHUNK = 196  # feature rows of one model window (the paper's T), in canonical frames
STREAM_WINDOW = 96  # feature rows of a stream-mode (live) window: as close to chunk mode as 196 rows on real clips
#                    (distance and jitter) and cheaper per hop; 64 is cheaper still but jitters more at small hops
#                    (docs/runtime.md, "The live window")
BETA_DIM = 6  # Anny phenotype values: gender, age, muscle, weight, height, proportions
ALPHA_MAX = 2.0  # stylisation strength range is [0, ALPHA_MAX]
ALPHA_DEFAULT = 0.5  # stylisation strength at inference when none is given
