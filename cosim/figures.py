"""The paper's figures (2-5) as PNG files."""
from __future__ import annotations

from pathlib import Path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    _plt().close(fig)
    return path


def open_loop_figure(result, path: Path, k: float) -> Path:
    """Fig. 2: positions y0 = u/k, y1..yN without control."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(result.t, result.u / k, label="y0 = u/k", color="k", lw=1.2)
    for i in range(result.n):
        ax.plot(result.t, result.y[:, i], label=f"y{i + 1}", lw=1)
    ax.plot(result.t, result.F_ref, "--", color="gray", lw=1, label="F*")
    ax.set(xlabel="time [s]", ylabel="position [m]", title="Fig. 2: flexible cable without control")
    ax.legend(loc="best", ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def closed_loop_figures(result, out_dir: Path) -> list[Path]:
    """Figs. 3/4a (F vs F*), 4b (e_F = F* - F), 5a (u) and 5b (sigma)."""
    plt = _plt()
    t, n = result.t, result.n
    paths = []

    fig, ax = plt.subplots(figsize=(7, 4))
    for i in range(n - 1):
        ax.plot(t, result.y[:, i], lw=0.8, alpha=0.6, label=f"y{i + 1}")
    ax.plot(t, result.F_ref, "--", color="k", lw=1.2, label="F*")
    ax.plot(t, result.y[:, n - 1], color="C3", lw=1.2, label=f"F = y{n}")
    ax.set(xlabel="time [s]", ylabel="position [m]", title="Figs. 3/4a: tracking with the sliding-mode controller")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    paths.append(_save(fig, out_dir / "fig3_4a_tracking.png"))

    # one signal against time per figure: (signal, line width, y label, title, file)
    for signal, lw, ylabel, title, name in (
            (result.error, 1, "e_F = F* - F [m]", "Fig. 4b: tracking error", "fig4b_error.png"),
            (result.u, 0.6, "u_f [N]", "Fig. 5a: control input", "fig5a_input.png"),
            (result.sigma, 0.6, "sigma [m/s^5]", "Fig. 5b: sliding surface", "fig5b_sigma.png")):
        fig, ax = plt.subplots(figsize=(7, 3.5))
        ax.plot(t, signal, lw=lw)
        ax.set(xlabel="time [s]", ylabel=ylabel, title=title)
        ax.grid(alpha=0.3)
        paths.append(_save(fig, out_dir / name))
    return paths
