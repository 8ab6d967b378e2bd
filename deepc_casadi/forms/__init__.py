"""QP forms of the DeePC problem, one module per form, picked by ``reg_g``.

Each form implements :class:`~deepc_casadi.forms.base.QPForm`. :func:`register` adds one
(a user's or a test's form too); :func:`form_for` and :func:`build_qp` pick the form that
solves a problem's ``reg_g``.

Examples
--------
>>> from deepc_casadi.forms import form_for
>>> form_for("l1").__name__, form_for("projection").__name__
('L1Dual', 'ReducedPrimal')
"""

from __future__ import annotations

from ..problem import ProblemSpec
from .base import QPForm
from .l1_dual import L1Dual
from .reduced_primal import ReducedPrimal

__all__ = ["QPForm", "L1Dual", "ReducedPrimal", "build_qp", "form_for", "register", "FORMS"]

#: ``reg_g`` -> the form class that solves it
FORMS: dict[str, type[QPForm]] = {}


def register(form: type[QPForm], *, replace: bool = False) -> type[QPForm]:
    """Make ``form`` the form of each of its ``reg_g`` values.

    Parameters
    ----------
    form : type
        A subclass of :class:`QPForm` with ``reg_g`` set.
    replace : bool
        Allow replacing a registered form (default False).

    Returns
    -------
    type
        ``form`` (usable as a class decorator).

    Raises
    ------
    TypeError
        If ``form`` is not a :class:`QPForm` subclass.
    ValueError
        If one of its ``reg_g`` has a form already and ``replace`` is False.
    """
    if not (isinstance(form, type) and issubclass(form, QPForm)):
        raise TypeError(f"form must be a subclass of QPForm, got {form!r}")
    taken = [r for r in form.reg_g if r in FORMS and FORMS[r] is not form]
    if taken and not replace:
        raise ValueError(f"reg_g {taken} already solved by {FORMS[taken[0]].__name__}")
    for r in form.reg_g:
        FORMS[r] = form
    return form


def form_for(reg_g: str) -> type[QPForm]:
    """The form class registered for ``reg_g``.

    Parameters
    ----------
    reg_g : str
        The regularizer on ``g``.

    Returns
    -------
    type

    Raises
    ------
    ValueError
        If no form solves it.
    """
    try:
        return FORMS[reg_g]
    except (KeyError, TypeError):
        raise ValueError(f"reg_g must be one of {tuple(FORMS)}, got {reg_g!r}") from None


def build_qp(spec: ProblemSpec) -> QPForm:
    """Build the registered QP form that suits ``spec.reg_g``.

    Parameters
    ----------
    spec : ProblemSpec
        The problem.

    Returns
    -------
    QPForm
        :class:`L1Dual` for ``reg_g = "l1"``, :class:`ReducedPrimal` for ``"l2"`` and
        ``"projection"`` (unless another form was registered).
    """
    return form_for(spec.reg_g)(spec)


register(L1Dual)
register(ReducedPrimal)
