"""One picture of ``nerfpose dataset stats``: a row per split, a column per figure."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..farm.stats import AZIMUTH_BINS, ELEVATION_BINS, SplitStats, pose_cell

COLUMNS = ("box side (px)", "visib_fract", "saturated / black pixels (%)", "mean 8-bit value", "visible objects per image",
           "camera in object frame")


def plot_stats(stats: dict[str, SplitStats], path: str | Path, min_box_px: int) -> Path:
    """Histograms per split (box sides with the ``min_box_px`` line, visible fractions, saturated
    and black fractions, mean values, objects per image) and a pose-coverage map; written as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(stats.values())
    fig, axes = plt.subplots(len(rows), len(COLUMNS), figsize=(3.2 * len(COLUMNS), 2.6 * len(rows)), squeeze=False)
    for r, st in enumerate(rows):
        ax = axes[r]
        # the row's name on its first drawn axes (the captures have no box sizes)
        ax[2 if st.images_only else 0].set_ylabel(f"{st.name}\n({len(st.mean_value)} images)")
        if st.box_side_px:
            ax[0].hist(st.box_side_px, bins=20, color="tab:blue")
            ax[0].axvline(min_box_px, color="tab:red", ls="--", lw=1)
        if st.visib_fract:
            ax[1].hist(st.visib_fract, bins=np.linspace(0, 1, 21), color="tab:green")
        bins = np.linspace(0, max(5.0, 100 * max(st.saturated + st.black)), 21)
        ax[2].hist([100 * np.asarray(st.saturated), 100 * np.asarray(st.black)], bins=bins, label=["saturated", "black"],
                   color=["tab:orange", "k"])
        ax[2].legend(fontsize=7)
        ax[3].hist(st.mean_value, bins=np.linspace(0, 255, 35), color="tab:purple")
        for v in (70, 170):
            ax[3].axvline(v, color="tab:red", ls="--", lw=1)
        if st.objects_per_image:
            counts = np.bincount(st.objects_per_image)
            ax[4].bar(np.arange(len(counts)), counts, color="tab:gray")
        grid = np.zeros((ELEVATION_BINS, AZIMUTH_BINS))
        for e, a in zip(st.elevation_deg, st.azimuth_deg):
            grid[pose_cell(e, a)] += 1
        if st.elevation_deg:
            ax[5].imshow(grid, origin="lower", aspect="auto", extent=(0, 360, -1, 1), cmap="viridis")
            ax[5].set_xlabel("azimuth (deg)", fontsize=7)
            ax[5].set_ylabel("sin(elevation)", fontsize=7)
        if st.images_only:  # the captures: images, no instances
            for c in (0, 1, 4, 5):
                ax[c].axis("off")
        for c, title in enumerate(COLUMNS):
            if r == 0:
                ax[c].set_title(title, fontsize=9)
            ax[c].tick_params(labelsize=7)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
