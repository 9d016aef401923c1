"""Draw the feedforward/feedback control structure used throughout the book.

Run from anywhere:  python book/figures/make_fig1.py
Writes fig1_control_structure.png next to this script.  Only matplotlib is needed;
the drawing is deterministic, so re-running it gives the same picture.
"""
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import Circle, FancyBboxPatch  # noqa: E402

OUT = Path(__file__).with_name("fig1_control_structure.png")

BLOCK_W, BLOCK_H = 1.1, 0.8
SUM_R = 0.18
LINE = dict(color="black", lw=1.4)
ARROW = dict(arrowstyle="-|>", color="black", lw=1.4, mutation_scale=14,
             shrinkA=0, shrinkB=0)


def block(ax, x, y, label, color):
    """A rounded box centred at (x, y); returns its left/right/top/bottom anchors."""
    ax.add_patch(FancyBboxPatch((x - BLOCK_W / 2, y - BLOCK_H / 2), BLOCK_W, BLOCK_H,
                                boxstyle="round,pad=0.02,rounding_size=0.08",
                                fc=color, ec="black", lw=1.4))
    ax.text(x, y, label, ha="center", va="center", fontsize=17)
    return {"l": (x - BLOCK_W / 2, y), "r": (x + BLOCK_W / 2, y),
            "t": (x, y + BLOCK_H / 2), "b": (x, y - BLOCK_H / 2)}


def summer(ax, x, y):
    ax.add_patch(Circle((x, y), SUM_R, fc="white", ec="black", lw=1.4))
    return {"l": (x - SUM_R, y), "r": (x + SUM_R, y),
            "t": (x, y + SUM_R), "b": (x, y - SUM_R)}


def arrow(ax, p, q):
    ax.annotate("", xy=q, xytext=p, arrowprops=ARROW)


def line(ax, *pts):
    xs, ys = zip(*pts)
    ax.plot(xs, ys, **LINE)


def main():
    fig, ax = plt.subplots(figsize=(8.0, 3.0), dpi=150)
    y0, yff = 0.0, 1.35          # height of the feedback path and of the feedforward path
    x_r, x_s1, x_c, x_s2, x_g, x_y = 0.0, 1.3, 2.7, 4.1, 5.5, 7.5

    s1 = summer(ax, x_s1, y0)
    c = block(ax, x_c, y0, r"$C$", "#dbe9f6")
    s2 = summer(ax, x_s2, y0)
    g = block(ax, x_g, y0, r"$G$", "#f6e3d4")
    f = block(ax, x_c, yff, r"$F$", "#dff0d8")

    # reference in, split to feedforward and to the error summer
    x_split = 0.65
    line(ax, (x_r, y0), (x_split, y0))
    arrow(ax, (x_split, y0), s1["l"])
    ax.plot([x_split], [y0], "ko", ms=4)
    line(ax, (x_split, y0), (x_split, yff))
    arrow(ax, (x_split, yff), f["l"])
    ax.text(x_r + 0.05, y0 + 0.12, r"$r$", fontsize=15)

    # error -> C -> summer -> G
    arrow(ax, s1["r"], c["l"])
    ax.text((s1["r"][0] + c["l"][0]) / 2, y0 + 0.12, r"$e$", fontsize=15, ha="center")
    arrow(ax, c["r"], s2["l"])
    arrow(ax, s2["r"], g["l"])
    ax.text((s2["r"][0] + g["l"][0]) / 2, y0 + 0.12, r"$u$", fontsize=15, ha="center")

    # feedforward joins from above
    line(ax, f["r"], (x_s2, yff))
    arrow(ax, (x_s2, yff), s2["t"])
    ax.text(x_s2 + 0.1, (yff + y0) / 2 + 0.15, r"$u_{\mathrm{ff}}$", fontsize=15)

    # plant output and the unity feedback
    line(ax, g["r"], (x_y, y0))
    arrow(ax, (x_y - 0.3, y0), (x_y, y0))
    ax.text(x_y - 0.25, y0 + 0.12, r"$y$", fontsize=15, ha="center")
    x_tap, y_fb = x_y - 0.7, -1.0
    ax.plot([x_tap], [y0], "ko", ms=4)
    line(ax, (x_tap, y0), (x_tap, y_fb), (x_s1, y_fb))
    arrow(ax, (x_s1, y_fb), s1["b"])

    # signs at the summing junctions
    ax.text(s1["l"][0] - 0.05, y0 + 0.1, "+", fontsize=13, ha="right")
    ax.text(x_s1 + 0.1, y0 - 0.45, r"$-$", fontsize=15)
    ax.text(s2["l"][0] - 0.05, y0 + 0.1, "+", fontsize=13, ha="right")
    ax.text(x_s2 + 0.12, y0 + 0.22, "+", fontsize=13)

    ax.set_xlim(-0.1, 7.6)
    ax.set_ylim(-1.3, 2.0)
    ax.set_aspect("equal")
    ax.axis("off")
    fig.tight_layout(pad=0.2)
    # fixed metadata so that the PNG bytes do not change between runs
    fig.savefig(OUT, metadata={"Software": None})
    plt.close(fig)
    return OUT


if __name__ == "__main__":
    print(main())
