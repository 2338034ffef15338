"""A second, independent generator of synthetic RGB-D scenes, for evaluation only (issue 13 §6).

The project's generator (``objectfusion.synthetic``) is what the semantic stage is tuned on; a
pipeline tuned there can fit its look (value-noise textures, its chair and table models, a
figure-eight loop round a fixed cluster). This package makes scenes that share only the sensor
model and the ray caster with it: random office layouts (a desk with swivel chairs pushed in,
monitor, keyboard, mouse, mugs, book stacks...), other object models (models.py), cellular
textures (texture.py), other camera paths (orbit arc with a gaze tour, walk-by; trajectory.py),
and seeds from ``EVAL_SEEDS`` only (9000-9999) so nothing is tuned on them.

    seq = EvalSequence("orbit", frames=300, seed=9000)
    write_sequence(seq, "out/")    # same folder layout as `objectfusion synth`; `eval run --gt out/`

``bench/bench_generalisation.py`` reports the semantic figures on both generators.
"""

from objectfusion.synthetic_eval.sequence import EVAL_SCENES, EVAL_SEEDS, EvalSequence

__all__ = ["EvalSequence", "EVAL_SCENES", "EVAL_SEEDS"]
