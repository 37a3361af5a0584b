"""The two PnS forms every row names, and the published baselines the paper's rows are measured against.

- ``"paper"``: ``PnSConfig.paper()`` — the paper's Eq. 1–6 as written (no relative trace, no step
  embedding, the paper's aggregation, fusion into the decoder input only). Used for the rows that
  reproduce the paper's table.
- ``"extended"``: ``PnSConfig()`` defaults, with the extensions listed in :data:`EXTENSIONS`; shown
  as extra rows beside the paper's.

``PnSConfig.paper()`` / ``PnSConfig.from_form`` / ``PnSConfig.form`` come from ``pns_plugin.core.config``;
in a checkout that does not have them yet, a paper-form row is "not run" (never silently the extended form).

Published baselines (the rule of the evidence issue: the paper's rows use the official model):

- GATraj (Tables 1/3): ``published_attention=True`` (the official, degenerate interaction attention) and
  the official loss reduction — the official code averages the Laplace NLL over N × 12 × 2 (agents,
  steps, x/y) where our ``mdn_loss`` sums x and y (measured ratio 2.000), so regression : classification
  is 2 : 1 and λ means something else. The backbone flag proposed for this is the GATraj constructor
  argument ``loss_reduction="official"`` (default ``"sum_xy"``); :func:`published_gatraj_kwargs` uses it when
  the backbone has it and says so on the card when it does not.
- LAformer (Tables 2, 4–10): our defaults already follow the official code where it matters for
  training (NLL summed over steps and x/y, soft-target CE, Adam 1e-3, ×0.3 at 16/32/48, random x-flip,
  D = 64, λ_lane 0.9); :data:`LAFORMER_DIFFERENCES` lists what still differs, on every card.
"""

from __future__ import annotations

import inspect
from typing import Any

__all__ = ["PNS_FORMS", "EXTENSIONS", "FormUnavailable", "form_available", "pns_config", "form_of",
           "published_gatraj_kwargs", "GATRAJ_LOSS_REDUCTION", "LAFORMER_DIFFERENCES", "form_note"]

PNS_FORMS = ("paper", "extended")
#: What the extended form adds to the paper's Eq. 1–6 (each switchable in ``PnSConfig``; every run's card also
#: lists ``PnSConfig.extensions()`` of the config it trained).
EXTENSIONS = (
    "relative_trace: each candidate's observed trace embedded in the successor's frame, added to h^p",
    "step_embedding: a learned embedding of the future step added to each selected token",
    "attention pooling of the selected tokens with an empty-predecessor token",
    "residual fusion h + MLP([h, context])",
    "GATraj: the context also added to x_encoded (the input of the 20 mode embeddings)",
)
#: The constructor argument (and value) of the official loss reduction proposed for ``pns_backbones.gatraj``.
GATRAJ_LOSS_REDUCTION = ("loss_reduction", "official")
LAFORMER_DIFFERENCES = (
    "K = 5 numbers from the 10-mode model's 5 most probable modes unless --mode-models separate "
    "(official: a separately trained 5-mode model)",
    "the 10-mode model trains on the 5-mode schedule (official K = 10: 100 epochs, x0.5 every 10)",
    "no stage-two refinement unless asked (the released official checkpoints are stage-two models)",
    "headings averaged on the circle (the official code takes the arithmetic mean; a documented bug fix)",
)


class FormUnavailable(RuntimeError):
    """The requested PnS form cannot be built in this checkout."""


def _config_class():
    from pns_plugin.core.config import PnSConfig

    return PnSConfig


def form_available(form: str) -> bool:
    """Whether ``form`` can be built (``"paper"`` needs ``PnSConfig.paper()``)."""
    cls = _config_class()
    if form == "extended":
        return True
    if form == "paper":
        return hasattr(cls, "from_form") or hasattr(cls, "paper")
    raise ValueError(f"unknown PnS form {form!r}; forms: {PNS_FORMS}")


def pns_config(form: str, **overrides: Any):
    """The ``PnSConfig`` of ``form`` with ``overrides`` (e.g. ``top_k=3``); :class:`FormUnavailable` if missing."""
    cls = _config_class()
    if form not in PNS_FORMS:
        raise ValueError(f"unknown PnS form {form!r}; forms: {PNS_FORMS}")
    if not form_available(form):
        raise FormUnavailable("PnSConfig.paper() is not available in this checkout (pns_plugin/core/config.py)")
    if hasattr(cls, "from_form"):
        return cls.from_form(form, **overrides)
    if form == "paper":
        return cls.paper(**overrides)
    return cls(**overrides)


def form_of(pns: dict[str, Any] | None) -> str | None:
    """The form of a stored ``PnSConfig`` dict (``None`` without PnS)."""
    if pns is None:
        return None
    if pns.get("form") in PNS_FORMS:
        return pns["form"]
    cls = _config_class()
    try:
        config = cls.from_dict(pns)
    except Exception:  # noqa: BLE001 - a foreign dict: call it by its switches below
        config = None
    form = getattr(config, "form", None)
    if form in PNS_FORMS:
        return form
    if form_available("paper"):
        paper = pns_config("paper").to_dict()
        shared = [k for k in paper if k not in ("top_k", "loss_weight", "distance", "max_distance", "field_of_view",
                                                  "label_max_distance")]
        if all(pns.get(k) == paper[k] for k in shared):
            return "paper"
    return "extended"


def form_note(form: str | None) -> str:
    """One line for a card: which PnS a row ran."""
    if form is None:
        return "no PnS"
    if form == "paper":
        return "paper form: PnSConfig.paper(), the paper's Eq. 1-6 as written"
    return "extended form: PnSConfig() defaults; extensions: " + "; ".join(EXTENSIONS)


def _gatraj_parameters() -> set[str]:
    try:
        from pns_backbones.gatraj import GATraj
    except ImportError:  # torch_geometric missing: no GATraj at all
        return set()
    return set(inspect.signature(GATraj.__init__).parameters)


def published_gatraj_kwargs() -> tuple[dict[str, Any], str]:
    """``(kwargs, note)`` of the published GATraj baseline: official attention and, where the backbone
    has the flag, the official loss reduction (the note says which reduction the runs actually use)."""
    name, value = GATRAJ_LOSS_REDUCTION
    if name in _gatraj_parameters():
        return ({"published_attention": True, name: value},
                f"published GATraj: official attention, official loss reduction ({name}={value!r}: Laplace NLL "
                "averaged over agents x steps x (x, y))")
    return ({"published_attention": True},
            "published GATraj attention; the loss reduction is NOT the official one: this checkout's GATraj has "
            f"no {name}= argument, so the Laplace NLL is summed over x and y (twice the official regression "
            "weight); see reproductions/forms.py")
