"""The paper's figures (2-5) as matplotlib figures, and as the PNG files of a run folder.

The figures are made with :class:`matplotlib.figure.Figure`, not with ``pyplot``: no
backend is chosen and no global figure list is kept, so the same functions serve a run
folder (:func:`save`) and a notebook (:meth:`cosim.Run.plot`, which returns them).
"""
from __future__ import annotations

from pathlib import Path

# kind -> the figure's file in a run folder, in the paper's order
FILES = {
    "fig2": "fig2_open_loop.png",
    "fig3_4a": "fig3_4a_tracking.png",
    "fig4b": "fig4b_error.png",
    "fig5a": "fig5a_input.png",
    "fig5b": "fig5b_sigma.png",
}
OPEN_LOOP = ("fig2",)
CLOSED_LOOP = ("fig3_4a", "fig4b", "fig5a", "fig5b")
DPI = 110


def _figure(size):
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    return fig, fig.subplots()


def open_loop_figure(result, k: float):
    """Fig. 2: positions y0 = u/k, y1..yN without control.

    Parameters
    ----------
    result : cosim.loop.master.RunResult
        An open-loop run.
    k : float
        The spring stiffness [N/m] that turns the input into the position ``y0 = u/k``.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig, ax = _figure((7, 4))
    ax.plot(result.t, result.u / k, label="y0 = u/k", color="k", lw=1.2)
    for i in range(result.n):
        ax.plot(result.t, result.y[:, i], label=f"y{i + 1}", lw=1)
    ax.plot(result.t, result.F_ref, "--", color="gray", lw=1, label="F*")
    ax.set(xlabel="time [s]", ylabel="position [m]", title="Fig. 2: flexible cable without control")
    ax.legend(loc="best", ncol=3, fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def closed_loop_figure(result, kind: str):
    """One closed-loop figure: ``fig3_4a`` (F vs F*), ``fig4b`` (e_F = F* - F), ``fig5a`` (u), ``fig5b`` (sigma).

    Parameters
    ----------
    result : cosim.loop.master.RunResult
        A closed-loop run.
    kind : str
        One of :data:`CLOSED_LOOP`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    t, n = result.t, result.n
    if kind == "fig3_4a":
        fig, ax = _figure((7, 4))
        for i in range(n - 1):
            ax.plot(t, result.y[:, i], lw=0.8, alpha=0.6, label=f"y{i + 1}")
        paper = getattr(result, "F_paper", None)
        if paper is not None:  # the robust variant replanned: its reference beside the scenario's
            ax.plot(t, paper, ":", color="gray", lw=1.2, label="F* (the scenario's)")
        ax.plot(t, result.F_ref, "--", color="k", lw=1.2, label="F* (planned)" if paper is not None else "F*")
        ax.plot(t, result.y[:, n - 1], color="C3", lw=1.2, label=f"F = y{n}")
        ax.set(xlabel="time [s]", ylabel="position [m]",
               title="Figs. 3/4a: tracking with the sliding-mode controller")
        ax.legend(loc="best", fontsize=8)
    else:
        # one signal against time: (signal, line width, y label, title)
        signal, lw, ylabel, title = {
            "fig4b": (result.error, 1, "e_F = F* - F [m]", "Fig. 4b: tracking error"),
            "fig5a": (result.u, 0.6, "u_f [N]", "Fig. 5a: control input"),
            "fig5b": (result.sigma, 0.6, "sigma [m/s^5]", "Fig. 5b: sliding surface"),
        }[kind]
        fig, ax = _figure((7, 3.5))
        ax.plot(t, signal, lw=lw)
        ax.set(xlabel="time [s]", ylabel=ylabel, title=title)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def figure_kinds(open_loop: bool, has_open_loop: bool) -> tuple:
    """The kinds a run can draw, in the paper's order: Fig. 2 if ``has_open_loop``, the others unless ``open_loop``."""
    return (OPEN_LOOP if has_open_loop else ()) + (() if open_loop else CLOSED_LOOP)


def run_figures(result, open_loop=None, k: float = 1.0, kinds=None) -> dict:
    """The paper's figures of one run, by kind (:data:`FILES`), in the paper's order.

    Parameters
    ----------
    result : cosim.loop.master.RunResult
        The run: its closed-loop figures, or Fig. 2 if it is an open-loop run.
    open_loop : cosim.loop.master.RunResult, optional
        The open-loop companion of a closed-loop run, for Fig. 2.
    k : float
        The spring stiffness [N/m] for Fig. 2's ``y0 = u/k``.
    kinds : iterable of str, optional
        Only these kinds (default: every kind the runs can draw).

    Returns
    -------
    dict of str to matplotlib.figure.Figure
    """
    open_loop = result if result.open_loop else open_loop
    drawn = figure_kinds(result.open_loop, open_loop is not None)
    wanted = drawn if kinds is None else [kind for kind in drawn if kind in kinds]
    return {kind: (open_loop_figure(open_loop, k) if kind in OPEN_LOOP else closed_loop_figure(result, kind))
            for kind in wanted}


def save(figures: dict, out_dir: Path) -> list[Path]:
    """Write each figure of ``{kind: figure}`` to its PNG file (:data:`FILES`) in ``out_dir``.

    Parameters
    ----------
    figures : dict of str to matplotlib.figure.Figure
        As :func:`run_figures` returns them.
    out_dir : pathlib.Path
        The folder to write into.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    paths = []
    for kind, fig in figures.items():
        path = Path(out_dir) / FILES[kind]
        fig.savefig(path, dpi=DPI)
        paths.append(path)
    return paths
