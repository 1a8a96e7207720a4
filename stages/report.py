"""Stage ``report``: ``reports/report.md`` and ``reports/figures/`` from all variants' results
(:func:`drivesfm.report.write_report`).

Params: the whole ``params.yaml`` but ``executor`` (the report prints them: ``report.printed_params``,
and records their md5: ``python -m drivesfm.provenance`` says whether the report is from the current ones).
"""
from drivesfm import report
from drivesfm.params import params_path
from drivesfm.stage import run


def main(params, args):
    report.write_report(params, params_path().read_text())


if __name__ == "__main__":
    run(main, "report")
