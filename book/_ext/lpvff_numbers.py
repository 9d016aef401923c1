"""Glued numbers as a reader writes them.

A format such as ``.2g`` prints ``9.8e-08``, ``1.5e+04`` or ``1e+02``: computer notation.  This
Sphinx extension rewrites every pasted glue value (an inline node with class ``pasted-text``) that
is a single number in that notation:

* exponents from 1 to 3 become the plain integer it stands for (``1e+02`` -> ``100``,
  ``3.8e+03`` -> ``3800``): no digits are added, the value is the same;
* other exponents become a mantissa times a power of ten with a superscript exponent
  (``9.8e-08`` -> ``9.8 × 10<sup>−8</sup>``, ``1.5e+04`` -> ``1.5 × 10<sup>4</sup>``).

The mantissa keeps exactly the digits the format printed.  ``plain(text)`` is the rule itself.
"""
from __future__ import annotations

import re

from docutils import nodes
from sphinx.transforms.post_transforms import SphinxPostTransform

SCI = re.compile(r"^(?P<sign>[-+]?)(?P<mant>\d+(?:\.\d+)?)[eE](?P<exp>[-+]?\d+)$")


def plain(text: str) -> tuple[str, str] | None:
    """``(mantissa part, exponent of ten)`` for a number in e-notation, else None.

    The exponent is '' when the number is written out in full (exponents 1 to 3)."""
    m = SCI.match(text.strip())
    if m is None:
        return None
    sign = "−" if m.group("sign") == "-" else ""
    mant, exp = m.group("mant"), int(m.group("exp"))
    if exp == 0:
        return sign + mant, ""
    if 1 <= exp <= 3:
        whole, _, frac = mant.partition(".")
        if len(frac) <= exp:                     # an integer: move the point, pad with zeros
            return sign + str(int(whole + frac.ljust(exp, "0"))), ""
        return sign + whole + frac[:exp] + "." + frac[exp:], ""
    return f"{sign}{mant}\u00a0×\u00a010", str(exp).replace("-", "−")


class ReadableNumbers(SphinxPostTransform):
    default_priority = 900       # after myst-nb has pasted the glued values

    def run(self, **kwargs) -> None:
        for node in list(self.document.findall(nodes.inline)):
            if "pasted-text" not in node.get("classes", []):
                continue
            text = node.astext()
            parts = plain(text)
            if parts is None:
                continue
            head, sup = parts
            node.children = []
            node += nodes.Text(head)
            if sup:
                node += nodes.superscript(sup, sup)


def setup(app):
    app.add_post_transform(ReadableNumbers)
    return {"parallel_read_safe": True, "parallel_write_safe": True}
