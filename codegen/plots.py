"""PNG heatmaps of every gain of a map over mass x gear ratio."""

from __future__ import annotations

import io

import numpy as np

__all__ = ["GAIN_PANELS", "heatmaps_png"]

#: (file suffix, dataset key, component index or None, title with unit)
GAIN_PANELS = (
    ("K_theta", "K", 0, "eMPC K[0] on twist error, N m/rad"),
    ("K_rate", "K", 1, "eMPC K[1] on twist-rate error, N m s/rad"),
    ("gamma", "gamma", None, "eMPC gamma (filter pole 1 + gamma), -"),
    ("L_theta", "L", 0, "observer L[0] (predictor form), s"),
    ("L_rate", "L", 1, "observer L[1] (predictor form), -"),
    ("K_lqr_theta", "K_lqr", 0, "LQR K[0], N m/rad"),
    ("K_lqr_rate", "K_lqr", 1, "LQR K[1], N m s/rad"),
    ("radius_empc", "cl_radius_empc", None, "eMPC closed-loop spectral radius, -"),
)


def heatmaps_png(dataset: dict) -> dict[str, bytes]:
    """One PNG per gain, ``<name>_<gain>.png`` -> bytes; breakpoints marked.

    Rendered with the non-interactive Agg backend and without a timestamp in
    the PNG metadata, so the same map gives the same bytes.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    mass = np.asarray(dataset["axes"]["mass"], dtype=float)
    gear = np.asarray(dataset["axes"]["gear_ratio"], dtype=float)
    out = {}
    for suffix, key, comp, title in GAIN_PANELS:
        data = np.asarray(dataset[key], dtype=float)
        if comp is not None:
            data = data[..., comp]
        fig, ax = plt.subplots(figsize=(6.4, 4.8), dpi=100)
        mesh = ax.pcolormesh(gear, mass, data, shading="gouraud", cmap="viridis")
        gg, mm = np.meshgrid(gear, mass)
        ax.plot(gg.ravel(), mm.ravel(), "k.", markersize=4, label="breakpoints", clip_on=False, zorder=3)
        ax.set_xlabel("gear ratio, -")
        ax.set_ylabel("vehicle mass, kg")
        ax.set_title(f"{dataset['name']}: {title}")
        fig.colorbar(mesh, ax=ax)
        fig.tight_layout()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", metadata={"Software": None})
        plt.close(fig)
        out[f"{dataset['name']}_{suffix}.png"] = buf.getvalue()
    return out
