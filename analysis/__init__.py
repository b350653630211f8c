"""hcbench's analysis library (one module per family; importing the package loads none)."""

from pathlib import Path

#: plotly.js's cartesian partial bundle (bar, box, heatmap, scatter: every trace hcbench
#: draws), gzipped, MIT (``vendor/plotly-LICENSE.txt``): the offline report inlines it and
#: the live pages load it (``/vendor/plotly-cartesian.min.js``).
PLOTLY_BUNDLE = Path(__file__).resolve().parent / "vendor" / "plotly-cartesian.min.js.gz"
