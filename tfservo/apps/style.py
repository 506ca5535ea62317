"""One name, one colour and one line style for each thing both figure.png and the Rerun recording draw.

A reader who has seen ``ε_f`` as a grey dashed line in figure.png finds the same grey dashed ``ε_f`` in the
recording's norm plot. :mod:`tfservo.apps.figures` reads :attr:`Style.hex`, the recording (:mod:`tfservo.apps.record`)
reads :attr:`Style.rgb`; both read :attr:`Style.label` and :attr:`Style.dashed`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

from tfservo.core.text import escape_control

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.figure import Figure


@dataclass(frozen=True)
class Style:
    """How one series is drawn: ``label`` (the legend / series name), ``rgb`` (0..255), ``dashed`` (bounds are)."""

    label: str
    rgb: tuple[int, int, int]
    dashed: bool = False

    @property
    def hex(self) -> str:
        """The colour as ``#rrggbb`` (matplotlib)."""
        return "#{:02x}{:02x}{:02x}".format(*self.rgb)


#: ||g||, the true tracking error (and the true robot's pose and path)
NORM_G = Style("‖g‖", (31, 119, 180))
#: ||z_hat||, the controller's estimated transverse error (and the estimated robot's pose and path)
NORM_ZHAT = Style("‖ẑ‖", (255, 127, 14))
#: eps_f, the transverse-function bound on ||g|| under ideal tracking (Prop. III.1)
EPS_F = Style("ε_f", (110, 110, 110), dashed=True)
#: the a-priori ultimate bound of the ideal case, eps_f + ||c_r||max ∫||e^{Ks}||ds (tfservo.runner.theory.bound_ideal)
BOUND_IDEAL = Style("a-priori bound ε_f + ‖c_r‖·∫‖e^{Ks}‖", (192, 57, 43), dashed=True)
#: the bound a scenario's ultimate-bound check uses (its expect: expression, a priori or a reviewed reference)
BOUND_CHECK = Style("checked bound", (142, 68, 173), dashed=True)
#: Proposition IV.1 with gamma1 observed on the run itself: a consistency check, not an a-priori bound
BOUND_OBSERVED_G1 = Style("Prop. IV.1 with observed γ1 (consistency)", (200, 170, 40), dashed=True)
#: the reference frame F_r (pose g_or, path)
REFERENCE = Style("reference F_r", (85, 85, 85))
#: the detected image points (rings in the camera view)
DETECTED = Style("detected", (255, 200, 0))
#: the image points the estimator predicts from g_hat (dots)
PREDICTED = Style("predicted from ĝ", (230, 0, 230))
#: the exact projection of the true markers, where the world knows it
TRUE_PROJECTION = Style("true projection", (0, 200, 200))
#: xi, the pan angle (figure.png's pan panel)
XI = Style("ξ (pan angle)", (44, 160, 44))
#: s_2 = s_m, the middle marker's signal that the pan law (eq. 23) drives to s_2*
S_M = Style("s₂ = s_m (middle marker)", (140, 86, 75))

#: every style by a short key
ALL: dict[str, Style] = {
    "norm_g": NORM_G,
    "norm_zhat": NORM_ZHAT,
    "eps_f": EPS_F,
    "bound_ideal": BOUND_IDEAL,
    "bound_check": BOUND_CHECK,
    "bound_observed_gamma1": BOUND_OBSERVED_G1,
    "reference": REFERENCE,
    "detected": DETECTED,
    "predicted": PREDICTED,
    "true_projection": TRUE_PROJECTION,
    "xi": XI,
    "s_m": S_M,
}


def plain_text(fig: Figure) -> Figure:
    """``fig`` with every text drawn as written (issue 17): titles, axis labels, legends, annotations and fixed tick
    labels hold free text (a scenario's description and name, a sweep's values and labels, an expression), and
    matplotlib would read ``$...$`` in them as mathtext (``$\\foo$`` fails the whole figure) or hand them to TeX. Each
    such text gets ``parse_math=False, usetex=False`` and its control characters but newlines escaped; tick labels
    given as text (``set_xticks(..., labels)``: made again at each draw, by a function formatter) have their ``$``
    escaped. Number tick labels are left to their formatter (a log axis's ``10^k`` is mathtext). Returns ``fig``."""
    from matplotlib.axis import Axis
    from matplotlib.text import Text
    from matplotlib.ticker import FixedFormatter, Formatter, FuncFormatter

    def escaped(fmt: Formatter) -> Formatter:
        if not isinstance(fmt, FixedFormatter | FuncFormatter) or getattr(fmt, "_tfservo_plain", False):
            return fmt
        out = FuncFormatter(lambda x, pos: _visible(str(fmt(x, pos))).replace("$", r"\$"))
        out._tfservo_plain = True  # type: ignore[attr-defined]
        return out

    def texts(artist: Artist) -> Iterator[Text]:
        for child in artist.get_children():
            if isinstance(child, Axis):  # its label; its ticks and offset are the formatters' (numbers)
                yield child.label
                child.set_major_formatter(escaped(child.get_major_formatter()))
                child.set_minor_formatter(escaped(child.get_minor_formatter()))
                continue
            if isinstance(child, Text):
                yield child
            yield from texts(child)

    for t in texts(fig):
        t.set_parse_math(False)
        t.set_usetex(False)
        t.set_text(_visible(t.get_text()))
    return fig


def _visible(text: str) -> str:
    """``text`` with its control characters but newlines escaped (:func:`tfservo.core.text.escape_control`): no font
    has a glyph for ``ESC``, and matplotlib's warning would print it raw."""
    return "\n".join(escape_control(line) for line in text.split("\n")) if not text.isprintable() else text
