"""Stage ``evaluate@<variant>``: ATE under three alignments (Sim(3), SE(3) at the road scale, SE(3) at
the path-length scale) and RPE with evo; and, as an additional number, the ATE of the road stage's
drift-corrected path (``road/<variant>/trajectory.txt``, made with the camera-height prior).

Evaluates the final (bundle-refined) model, and the model as mapped for
comparison; the road scale comes from ``road/<variant>/summary.json``. Writes the
DVC metrics file ``metrics/<variant>.json`` and, in ``eval/<variant>/``,
``trajectory.txt`` (the final estimate under the headline alignment
``evaluation.alignment``, in the poses.txt format; without ground truth the estimate in its
model frame, in metres at the road scale when there is one, else model units) and the two DVC plots ``frames.csv``
(its per-frame ATE and RPE) and ``top_view.csv`` (top-view positions of the ground
truth and that aligned estimate); ``frames.csv`` has one row per frame and error
(``ATE``, ``RPE``). Params: ``evaluation``, ``variants.<variant>.label``.

The variant's time is the sum of the wall times in ``timings/`` of the stages it
needs; those files are deliberately not dependencies (see drivesfm/timing.py).
"""
from drivesfm import metrics
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    metrics.write_evaluation(name, metrics.evaluate_variant(name, variant, params.evaluation))


if __name__ == "__main__":
    run(main, "evaluate")
