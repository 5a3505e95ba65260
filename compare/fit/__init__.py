"""Fitting: a method's ceiling, its continuous inputs fitted to the truth by gradient descent.

The report scores each method as configured; a fit asks how much of that error belongs to the
configuration and how much to the technique. It renders the method differentiably (the cube-map
renderer's own frame in drjit's AD types, :func:`envmap_core.backend.differentiable`), descends on
the masked error against the scene's truth (Adam with a decaying learning rate) and scores the
method before and after with the case engine, as the report scores it.

- :mod:`~compare.fit.adam`: the optimizer (Adam, Kingma and Ba 2015) and its learning-rate schedule;
- :mod:`~compare.fit.fit`: the fittable inputs of each method, the fit itself and its JSON;
- :mod:`~compare.fit.texels`: the texel ceiling, the cube map's texels fitted with the lookup fixed and
  scored from a held-out camera;
- :mod:`~compare.fit.page`: a fit's page for the viewer (the truth, as configured, as fitted, the error maps);
- :mod:`~compare.fit.cache`: fits kept by content, as the references are;
- :mod:`~compare.fit.ceilings`: the report's ceiling table (as configured, fitted, the texel ceiling).
"""

from compare.fit.fit import *  # noqa: F401,F403  (the fit's API)
from compare.fit.fit import __all__ as _fit_all
from compare.fit.texels import *  # noqa: F401,F403
from compare.fit.texels import __all__ as _texels_all

__all__ = [*_fit_all, *_texels_all]
