"""Stage ``pair@<variant>``: the image pairs to match -> ``pairs/<variant>/pairs.txt``.

Params: ``variants.<variant>.pairs`` (method, and the window k from ``temporal.k``).
The summary records the pairing used (method, k) for the metrics and sweeps.
"""
from drivesfm import artifacts, pairs
from drivesfm.io import atomic_path
from drivesfm.sequence import read_frame_list
from drivesfm.stage import run, variant_arg


def main(params, args):
    name, variant = variant_arg(params, args)
    names = read_frame_list(artifacts.FRAME_LIST)
    with atomic_path(artifacts.pairs_dir(name), is_dir=True) as tmp:
        pair_list = pairs.make_pairs(names, variant.pairs)
        artifacts.write_pairs(tmp / artifacts.PAIRS, pair_list)
        artifacts.write_summary(tmp, {"num_pairs": len(pair_list), "method": variant.pairs.method,
                                      "k": variant.pairs.k if variant.pairs.method == "window" else None})


if __name__ == "__main__":
    run(main, "pair")
