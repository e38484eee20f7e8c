"""The paper's experiment end to end (``nerfpose experiment MANIFEST --out DIR``).

build -> NeRFs -> pretrain coarse + refiner (mesh renders, ``pretrain`` split) -> fine-tune
both (NeRF renders, ``train_pbr``) -> estimate on ``test`` in three configurations (mesh +
pretrained "MegaPose", NeRF + pretrained "Ours", NeRF + fine-tuned "Ours(f)") -> ``nerfpose
eval`` per configuration and material -> ``experiment.md`` / ``experiment.json``, a bar chart
and an overlay sheet. Every step is resumable with its own marker (steps.py).

May import: every stage (it is the last one: it runs them all); nothing imports it but the CLI.
"""
