"""Sphinx configuration of the lunarshape documentation.

Built with ``sphinx-build -W --keep-going -b html docs docs/_build/html`` (``make docs``): every
warning is an error. The API reference is generated from the docstrings (numpydoc); nothing is
mocked — every module of ``pipeline``, ``framelets`` and ``contour`` imports in the project's venv.
"""
import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pipeline  # noqa: E402  (the version, and a first proof that the package imports)

project = "lunarshape"
author = "the lunarshape authors"
copyright = "lunarshape authors; MIT licence"
release = getattr(pipeline, "__version__", "0.1.0")
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
]

# No intersphinx: the build must not need the network.

templates_path = ["_templates"]
exclude_patterns = ["_build", "guide/jones_offset_table.rst", "MAKE_AND_PYPROJECT.txt", "Thumbs.db", ".DS_Store"]
root_doc = "index"
language = "en"

# cross-references that do not resolve are not warnings (the docstrings name NumPy, SciPy and
# their own private helpers freely); everything else is
nitpicky = False

# ---- autodoc / autosummary ------------------------------------------------------------------
autosummary_generate = True             # the module pages under api/generated/, from the templates
autosummary_imported_members = False
autosummary_ignore_module_all = True
autodoc_default_options = {
    "members": True,
    "undoc-members": True,              # every public name is listed, documented or not
    "show-inheritance": True,
}
autodoc_member_order = "bysource"
autodoc_typehints = "none"              # the signatures stay as written; types are in the docstrings
autoclass_content = "class"
add_module_names = False
python_display_short_literal_types = True

# ---- numpydoc ------------------------------------------------------------------------------------
numpydoc_show_class_members = False     # autodoc lists the members; numpydoc would list them twice
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks = set()      # the docstrings are checked by the build, not by numpydoc's style rules

# ---- HTML --------------------------------------------------------------------------------------
html_theme = "pydata_sphinx_theme"
html_title = f"lunarshape {release}"
html_theme_options = {
    "navigation_depth": 3,
    "show_toc_level": 2,
    "navbar_align": "left",
    "footer_start": ["copyright"],
    "footer_end": ["sphinx-version", "theme-version"],
    "secondary_sidebar_items": ["page-toc"],
}
toc_object_entries_show_parents = "hide"   # the page's table of contents: "sigma_rad()", not "AttitudeResult.sigma_rad()"
html_show_sourcelink = False
html_copy_source = False


# ---- imported objects ------------------------------------------------------------------------------
# autodoc documents only what a module defines (an imported class or function is left to its own
# module). Sphinx 9 applies that rule after it has formatted each member's signature, which for
# imported third-party objects runs numpydoc over *their* docstrings (scipy's cKDTree fails there
# with "error while formatting signature"). Skipping members defined outside lunarshape's packages
# before that step applies the same rule earlier: nothing that would have been documented is lost.
import inspect  # noqa: E402

OWN_PACKAGES = ("pipeline", "framelets", "contour")


def _skip_foreign(app, what, name, obj, skip, options):
    if what == "module" and (inspect.isclass(obj) or inspect.isroutine(obj)):
        module = getattr(obj, "__module__", None) or ""
        if module.split(".")[0] not in OWN_PACKAGES:
            return True
    return None


def setup(app):
    app.connect("autodoc-skip-member", _skip_foreign)
