"""Evaluation: BOP pose errors and average recalls, 3D IoU, rotation/translation recalls,
BOP results CSV I/O and the paper's tables (pure numpy/scipy).

Modules: ``errors`` (MSSD, MSPD, ADD, ADI, re, te, re_sym_axis), ``symmetries``
(models_info -> symmetry transforms), ``recall`` (BOP matching and recall), ``iou3d``,
``results`` (CSV), ``evaluate`` (in-memory pipeline), ``report`` (``run_eval``), ``cli``.
"""

__all__ = ["run_eval"]


def __getattr__(name: str):
    # ``run_eval`` on first use: ``nerfpose.eval.cli`` is imported by every ``nerfpose`` command
    # to build its parser, and should not pull in scipy with the package
    if name == "run_eval":
        from .report import run_eval

        return run_eval
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
