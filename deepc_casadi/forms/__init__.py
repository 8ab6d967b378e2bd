"""QP forms of the DeePC problem, one module per form, picked by the problem.

Each form implements :class:`~deepc_casadi.forms.base.QPForm`. :func:`register` adds one
(a user's or a test's form too) as the form of its ``reg_g`` values; :func:`form_for` and
:func:`build_qp` pick, for a problem, the registered form of its ``reg_g`` when it
``supports`` the problem (the fast forms: the basic problem), else the first of
:data:`GENERAL` that does (the general problem's terms: docs/problem.md).

Examples
--------
>>> from deepc_casadi.forms import form_for
>>> form_for("l1").__name__, form_for("projection").__name__
('L1Dual', 'ReducedPrimal')
"""

from __future__ import annotations

from ..problem import ProblemSpec
from .base import QPForm
from .full_primal import FullPrimal
from .l1_dual import L1Dual
from .l1_dual_terms import L1DualTerms
from .reduced_primal import ReducedPrimal

__all__ = [
    "QPForm",
    "L1Dual",
    "L1DualTerms",
    "ReducedPrimal",
    "FullPrimal",
    "build_qp",
    "form_for",
    "register",
    "FORMS",
    "GENERAL",
]

#: ``reg_g`` -> the form class that solves it
FORMS: dict[str, type[QPForm]] = {}
#: the forms tried, in order, for a problem its ``reg_g``'s form does not support
GENERAL: list[type[QPForm]] = [ReducedPrimal, L1DualTerms, FullPrimal]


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


def form_for(reg_g: str | ProblemSpec) -> type[QPForm]:
    """The form class for ``reg_g``, or for a whole problem.

    Parameters
    ----------
    reg_g : str or ProblemSpec
        The regularizer on ``g`` (its registered form), or a problem: the registered form
        of its ``reg_g`` when that ``supports`` it, else the first of :data:`GENERAL` that
        does.

    Returns
    -------
    type

    Raises
    ------
    ValueError
        If no form solves it.
    """
    spec = reg_g if isinstance(reg_g, ProblemSpec) else None
    key = spec.reg_g if spec is not None else reg_g
    try:
        form = FORMS[key]
    except (KeyError, TypeError):
        raise ValueError(f"reg_g must be one of {tuple(FORMS)}, got {key!r}") from None
    if spec is None or form.supports(spec):
        return form
    for form in GENERAL:
        if form.supports(spec):
            return form
    raise ValueError(f"no QP form supports this problem (terms: {spec.general_terms()})")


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
        ``"projection"`` (unless another form was registered); with general terms,
        :class:`ReducedPrimal` or :class:`FullPrimal` (:func:`form_for`).
    """
    return form_for(spec)(spec)


register(L1Dual)
register(ReducedPrimal)
