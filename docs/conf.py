"""Sphinx configuration of the bayesbrdf documentation (``make docs``).

Built offline: no intersphinx. The notebooks are stored without outputs and executed by the
build, in quick mode (``BAYESBRDF_QUICK=1`` unless set otherwise: short but real runs, which the
notebooks label as such); an error in a notebook fails the build.
"""

import os

from docutils import nodes
from sphinx.application import Sphinx
from sphinx.transforms import SphinxTransform

import bayesbrdf

project = "bayesbrdf"
author = "bayesbrdf contributors"
copyright = "2026, bayesbrdf contributors"
release = bayesbrdf.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "sphinxarg.ext",
]

exclude_patterns = ["_build", "**.ipynb_checkpoints", "api/generated/*.rst.txt"]
myst_enable_extensions = ["colon_fence", "dollarmath", "deflist"]
myst_heading_anchors = 3
# Resolve [](#target) links in the std domain only: sphinx-argparse warns on every lookup.
myst_ref_domains = ["std"]
os.environ.setdefault("BAYESBRDF_QUICK", "1")  # inherited by the notebooks' kernels
nb_execution_mode = "force"
nb_execution_timeout = 1800
nb_execution_raise_on_error = True
nb_execution_show_tb = True

autosummary_generate = True
templates_path = ["_templates"]  # module pages document their public members
autodoc_typehints = "none"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "pydata_sphinx_theme"
html_title = "bayesbrdf"
html_theme_options = {"navigation_depth": 2, "show_toc_level": 2}
html_static_path: list[str] = []


class PlainBars(SphinxTransform):
    """``|N|`` in a CLI help string is plain text, not an RST substitution (sphinx-argparse)."""

    default_priority = 210  # before docutils' Substitutions transform (220)

    def apply(self, **kwargs: object) -> None:
        """Turn each substitution reference back into the text it was written as."""
        for ref in list(self.document.findall(nodes.substitution_reference)):
            ref.replace_self(nodes.Text(f"|{ref.astext()}|"))


def setup(app: Sphinx) -> None:
    """Register the transform above."""
    app.add_transform(PlainBars)
