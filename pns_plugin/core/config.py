"""``PnSConfig``: every setting of the PnS module, in two forms: the paper's Eq. 1–6 and our extended one."""

from __future__ import annotations

import math
import numbers
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal

from pns_plugin.core.errors import ConfigError, InputTypeError
from pns_plugin.core.flags import flag

__all__ = ["PnSConfig", "PAPER_VALUES", "PAPER_FLAT_VALUES", "FORMS", "MAX_TOP_K", "OMITTED_AT_DEFAULT"]

#: The most predecessors per step a configuration may select (the paper's Table 5 goes to K = 5); a larger
#: K only pads the ``[successors, T_f, K]`` selection with missing predecessors.
MAX_TOP_K = 1024


def _finite(value: Any) -> bool:
    """A real number (not a bool), neither NaN nor infinite."""
    return isinstance(value, numbers.Real) and not isinstance(value, bool) and math.isfinite(value)

#: The named forms (:attr:`PnSConfig.form`): the paper's, read literally; the earlier reading of it
#: (``paper_flat``: backbone encodings, ``X^K`` of all steps flattened into the decoder's initial state),
#: kept so that results made with it stay explainable; and our extended form.
FORMS = ("paper", "paper_flat", "extended")

#: The value each extension and reading field takes in the paper's form (:meth:`PnSConfig.paper`).
PAPER_VALUES: dict[str, Any] = {
    "relative_trace": False,
    "step_embedding": False,
    "aggregation": "concat",
    "fusion": "concat",
    "extra_injection": False,
    "num_heads": 1,
    "label_max_distance": None,
    "label_trace": "vertices",
    "encoder": "own",
    "decoder_input": "per_step",
}

#: The earlier reading of the paper (:meth:`PnSConfig.paper_flat`): no extension, but the backbone's
#: encodings as ``h^i``/``h^p`` and the ``T_f`` steps' ``X^K_t`` flattened into one linear map to the
#: decoder's initial state.
PAPER_FLAT_VALUES: dict[str, Any] = {**PAPER_VALUES, "encoder": "backbone", "decoder_input": "initial_state"}


#: Fields added after run records were made, left out of :meth:`PnSConfig.to_dict` at their default value.
OMITTED_AT_DEFAULT: dict[str, Any] = {"label_trace": "vertices", "packed_encoder_attention": False}


@dataclass(frozen=True)
class PnSConfig:
    r"""Configuration of predecessor tracing (paper Sec. 3, implementation details and Tables 5–10).

    There are three named forms. :meth:`paper` is the paper's Eq. 1–8, read literally where the paper
    is explicit (its own encoder, ``X^K_t`` per future step); :meth:`paper_flat` is the earlier reading
    of the two points the paper leaves open (the backbone's encodings; every step's ``X^K_t`` flattened
    into the decoder's initial state), kept as a named variant; ``PnSConfig()`` is the *extended* form,
    our defaults, which adds five named extensions to the flat reading. :attr:`form` says which form a
    configuration is and :meth:`extensions` lists the extensions that are on.

    What each piece implements (equations numbered in their order in ``paper/pns_paper.tex``):

    - Eq. 1: ``s^{i,p} = Softmax(QKᵀ/√d_k) V`` with ``Q`` from ``h^p`` and ``K, V`` from the successor's
      tokens (its per-step motion encodings ``h^i_t`` over the observed horizon; see
      :class:`~pns_plugin.core.module.PnSInputs`). As written it is one head (``num_heads = 1``).
      The tracer also applies the usual output projection ``W_O`` to ``s``; it is a linear map read
      only by the first linear layer of Eq. 2's MLP, so it adds parameters but no expressiveness.
    - Eq. 2: ``π_t(h^i, h^p) = MLP(h^i, h^p, s^{i,p})``, one logit per future step ``t = 1..T_f``.
    - Eq. 3: softmax over the candidates ``N \ i`` of the same successor (padding and ``i`` itself are
      never candidates).
    - Eq. 4–5 (``h = GRU(MLP(X))``, ``h = h + SelfAtt(h)``) are the backbone's encoder and interaction
      module: PnS reads their output (``h^i``, ``h^p``) and adds nothing there.
    - Eq. 6: the ``K`` most probable predecessors per step, ``X^K_t = ConCat[(h^p_t, X̂^p_t)]_{p=1..K}``
      (``aggregation="concat"``: the ``T_f·K`` tokens of width ``D + 1`` concatenated in step order,
      then by descending probability; a missing predecessor is the zero token).
    - Fusion: "the decoder takes as input ``h^i_t`` and ``X^K_t``". The paper's own decoder starts with
      an MLP over that input; it is silent on how the extra input meets a backbone decoder whose input
      width is ``D``. We take the simplest reading that leaves the backbone's decoder untouched:
      ``fusion="concat"``, the decoder receives ``W [h^i ; X^K] + b`` (one linear layer from the
      concatenation to width ``D``, i.e. the decoder's first layer widened to read ``X^K``). The
      paper is also silent on the per-step ``h^i_t`` of a decoder that reads one vector for all
      steps; we concatenate the ``T_f`` steps' ``X^K_t``.
    - Training, the same in both forms: ``L_PnS = Σ_t CE`` (Eq. 7), the label rule after it (the
      candidate nearest to ``Y_t`` under φ, ``distance``) and the overall objective
      ``L = λ·L_PnS + L_cls + L_NLL`` (the paper's last equation, λ = ``loss_weight``).

    The extensions (each a field; :data:`PAPER_VALUES` holds the paper's value of each):

    - ``relative_trace`` — add an embedding of each candidate's observed trace as seen from the
      successor to ``h^p`` (tracer and aggregation).
    - ``step_embedding`` — add a learned embedding of the future step to each selected token.
    - ``aggregation="attention"`` — instead of concatenating, an MLP over each ``(h^p, prob)`` token
      and attention with ``h^i`` as query over the ``T_f·K`` tokens plus a learned empty-predecessor
      token (one context of width ``D``).
    - ``fusion="residual"`` — ``h^i + MLP([h^i, context])`` instead of the linear map of the concatenation.
    - ``extra_injection`` — adapters may add the predecessor context (``fused − h^i``) to other decoder
      inputs they name (GATraj: ``x_encoded``, from which its mode embeddings are projected).
    - ``num_heads > 1`` — multi-head attention in Eq. 1 (and in the attention aggregation).
    - ``label_max_distance`` — a step whose nearest candidate trace is farther than this has no
      predecessor (the paper always takes the arg-min).
    - ``label_trace="polyline"`` — Eq. 8 measures the distance to the *segments* of each candidate's
      observed trace instead of its vertices (:func:`~pns_plugin.core.labels.polyline_distances`): at
      2 Hz a moving car's trace vertices are metres apart, so the vertex form is coarse.

    ``encoder`` and ``decoder_input`` are readings of the paper, not extensions: the paper form takes
    ``("own", "per_step")``, ``paper_flat`` and the extended form ``("backbone", "initial_state")``.

    Args:
        top_k: number of predecessors selected per future step (Eq. 6; paper K = 2). A successor
            with fewer candidates gets zero (concat) or masked (attention) tokens.
        loss_weight: λ of the overall objective ``L = λ·L_PnS + L_cls + L_NLL`` (paper 0.5).
        distance: φ used for the ground-truth predecessor labels, ``"l2"`` (paper) or ``"l1"``.
        num_heads: heads of the scaled dot-product attention of Eq. 1 (paper: one).
        hidden_dim: width of the tracing MLP of Eq. 2 and of the attention aggregation's token MLP;
            ``None`` means the backbone's encoding width ``D``.
        max_distance: optional candidate filter (appendix Table 10): only candidates whose current
            position lies within this L2 distance (metres) of the successor's. ``None`` disables it.
        field_of_view: optional candidate filter: only candidates within ``±field_of_view/2`` radians
            of the successor's heading (the paper uses ``[-90°, 90°]``, i.e. ``math.pi``). ``None``
            disables it.
        label_max_distance: extension, see above. ``None`` is the paper's rule.
        label_trace: ``"vertices"`` (the paper's rule) or ``"polyline"`` (extension, see above).
        step_embedding: extension, see above (needs ``aggregation="attention"``: in the concatenation
            every token already has its own step position).
        zero_init_fusion: start the fusion so that the decoder input equals ``h^i`` (residual: the
            MLP's output layer at zero; concat: ``W = [I | 0]``, ``b = 0``), so attaching to a trained
            backbone leaves its predictions unchanged at step 0 (LoRA-style). Off by default, as in
            joint training from scratch. An initialisation, not an extension.
        add_loss_to_output: let the adapter add ``λ·L_PnS`` to the loss the model returns (for
            models that compute their loss inside ``forward``). The PnS loss is always available
            through :func:`pns_plugin.pns_output` as well.
        dropout: dropout inside the PnS MLPs.
        relative_trace: extension, see above.
        aggregation: ``"concat"`` (paper, Eq. 6) or ``"attention"`` (extension).
        fusion: ``"concat"`` (paper) or ``"residual"`` (extension).
        extra_injection: extension, see above.
        encoder: ``"own"`` (paper, Eq. 4–5 in the successor's frame) or ``"backbone"``.
        decoder_input: ``"per_step"`` (paper, ``X^K_t`` at step ``t``; needs ``aggregation="concat"``
            and ``fusion="concat"``) or ``"initial_state"``.
        packed_encoder_attention: with ``encoder="own"``, compute Eq. 5's self-attention only where its
            output is read (:class:`~pns_plugin.core.encoder.SuccessorFrameEncoder`, ``packed``): the same
            maths and parameters with less work, but other GEMM shapes, so the numbers agree with the
            default to float rounding, not bit for bit. Off by default (the run records were made without
            it); neither an extension nor a reading, so it changes no :attr:`form`. Left out of
            :meth:`to_dict` while off, so no record's key changes.
    """

    top_k: int = field(default=2, metadata=flag("--top-k", "predecessors per step, K (paper 2)", write="always"))
    loss_weight: float = field(default=0.5, metadata=flag("--lam", "λ (paper 0.5)", aliases=("--loss-weight",),
                                                         write="always"))
    distance: Literal["l2", "l1"] = field(default="l2", metadata=flag("--distance", "φ for the labels",
                                                                       choices=("l2", "l1"), write="always"))
    num_heads: int = 4
    hidden_dim: int | None = None
    max_distance: float | None = field(default=None, metadata=flag(
        "--max-distance", "candidate filter, metres (Table 10: 20)"))
    field_of_view: float | None = field(default=None, metadata=flag(
        "--fov-deg", "candidate filter, full field of view (Table 10: 180)", unit="degrees", dest="fov_deg"))
    label_max_distance: float | None = None
    label_trace: Literal["vertices", "polyline"] = field(default="vertices", metadata=flag(
        "--label-trace", "Eq. 8's trace: its vertices (paper) or the polyline through them (extension)",
        choices=("vertices", "polyline")))
    step_embedding: bool = True
    zero_init_fusion: bool = False
    add_loss_to_output: bool = True
    dropout: float = 0.0
    relative_trace: bool = True
    aggregation: Literal["attention", "concat"] = "attention"
    fusion: Literal["residual", "concat"] = "residual"
    extra_injection: bool = True
    encoder: Literal["own", "backbone"] = "backbone"
    decoder_input: Literal["per_step", "initial_state"] = "initial_state"
    packed_encoder_attention: bool = field(default=False, metadata=flag(
        "--packed-encoder-attention", "paper form: Eq. 5 only at the cells that are read (faster; same maths to "
        "float rounding, not bit-identical: docs/performance.md)"))

    def __post_init__(self) -> None:
        if isinstance(self.top_k, bool) or not isinstance(self.top_k, int) or not 1 <= self.top_k <= MAX_TOP_K:
            raise ConfigError(f"PnSConfig.top_k must be an integer in [1, {MAX_TOP_K}], got {self.top_k!r}")
        if not _finite(self.loss_weight) or self.loss_weight < 0:
            raise ConfigError(f"PnSConfig.loss_weight (λ) must be a finite number >= 0, got {self.loss_weight!r}")
        if self.distance not in ("l2", "l1"):
            raise ConfigError(f"PnSConfig.distance must be 'l2' or 'l1', got {self.distance!r}")
        if not isinstance(self.num_heads, int) or self.num_heads < 1:
            raise ConfigError(f"PnSConfig.num_heads must be an integer >= 1, got {self.num_heads!r}")
        if self.hidden_dim is not None and (isinstance(self.hidden_dim, bool) or not isinstance(self.hidden_dim, int)
                                            or self.hidden_dim < 1):
            raise ConfigError(f"PnSConfig.hidden_dim must be an integer >= 1 or None, got {self.hidden_dim!r}")
        if self.max_distance is not None and not (_finite(self.max_distance) and self.max_distance > 0):
            raise ConfigError(f"PnSConfig.max_distance must be a finite number > 0 or None, got {self.max_distance!r}")
        if self.label_max_distance is not None and not (_finite(self.label_max_distance)
                                                        and self.label_max_distance > 0):
            raise ConfigError(f"PnSConfig.label_max_distance must be a finite number > 0 or None, got "
                              f"{self.label_max_distance!r}")
        if self.field_of_view is not None and not 0 < self.field_of_view <= 2 * math.pi:
            raise ConfigError(
                f"PnSConfig.field_of_view must be in (0, 2π] radians or None, got {self.field_of_view!r}"
            )
        if self.label_trace not in ("vertices", "polyline"):
            raise ConfigError(
                f"PnSConfig.label_trace must be 'vertices' (paper) or 'polyline', got {self.label_trace!r}")
        if not _finite(self.dropout) or not 0 <= self.dropout < 1:
            raise ConfigError(f"PnSConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if self.aggregation not in ("attention", "concat"):
            raise ConfigError(
                f"PnSConfig.aggregation must be 'concat' (paper) or 'attention', got {self.aggregation!r}"
            )
        if self.fusion not in ("residual", "concat"):
            raise ConfigError(f"PnSConfig.fusion must be 'concat' (paper) or 'residual', got {self.fusion!r}")
        if self.encoder not in ("own", "backbone"):
            raise ConfigError(f"PnSConfig.encoder must be 'own' (paper) or 'backbone', got {self.encoder!r}")
        if self.decoder_input not in ("per_step", "initial_state"):
            raise ConfigError(
                f"PnSConfig.decoder_input must be 'per_step' (paper) or 'initial_state', got {self.decoder_input!r}"
            )
        if self.decoder_input == "per_step" and (self.aggregation != "concat" or self.fusion != "concat"):
            raise ConfigError(
                "PnSConfig.decoder_input='per_step' feeds each step's X^K_t to the decoder at step t and needs "
                f"aggregation='concat' and fusion='concat' (got {self.aggregation!r}, {self.fusion!r}); the "
                "attention aggregation and the residual fusion make one context for all steps: use "
                "decoder_input='initial_state' with them"
            )
        if not isinstance(self.packed_encoder_attention, bool):
            raise ConfigError(f"PnSConfig.packed_encoder_attention must be true or false, got "
                              f"{self.packed_encoder_attention!r}")
        if self.step_embedding and self.aggregation != "attention":
            raise ConfigError(
                "PnSConfig.step_embedding=True needs aggregation='attention': in the paper's concatenation "
                "(aggregation='concat') every token already sits at its own step position"
            )

    # ------------------------------------------------------------------------------------------ forms
    @classmethod
    def paper(cls, **overrides: Any) -> PnSConfig:
        """The paper's Eq. 1–6 as written (no extension on); ``overrides`` are applied on top."""
        return cls(**{**PAPER_VALUES, **overrides})

    @classmethod
    def paper_flat(cls, **overrides: Any) -> PnSConfig:
        """The earlier reading of the paper (:data:`PAPER_FLAT_VALUES`): backbone encodings, every step's
        ``X^K_t`` flattened into the decoder's initial state; ``overrides`` on top."""
        return cls(**{**PAPER_FLAT_VALUES, **overrides})

    @classmethod
    def extended(cls, **overrides: Any) -> PnSConfig:
        """Our extended form (the defaults, every extension on); same as ``PnSConfig(**overrides)``."""
        return cls(**overrides)

    @classmethod
    def from_form(cls, form: str, **overrides: Any) -> PnSConfig:
        """``"paper"`` → :meth:`paper`, ``"paper_flat"`` → :meth:`paper_flat`, ``"extended"`` →
        ``PnSConfig()``, with ``overrides`` on top."""
        if form == "paper":
            return cls.paper(**overrides)
        if form == "paper_flat":
            return cls.paper_flat(**overrides)
        if form == "extended":
            return cls(**overrides)
        raise ConfigError(f"unknown PnS form {form!r}; expected one of {list(FORMS)}")

    def extensions(self) -> list[str]:
        """Names of the extensions that are on, in a fixed order (empty for the paper's form)."""
        on = []
        if self.relative_trace:
            on.append("relative_trace")
        if self.step_embedding:
            on.append("step_embedding")
        if self.aggregation != "concat":
            on.append(f"{self.aggregation}_aggregation")
        if self.fusion != "concat":
            on.append(f"{self.fusion}_fusion")
        if self.extra_injection:
            on.append("extra_injection")
        if self.num_heads > 1:
            on.append("multi_head_attention")
        if self.label_max_distance is not None:
            on.append("label_max_distance")
        if self.label_trace == "polyline":
            on.append("polyline_trace")
        return on

    @property
    def form(self) -> Literal["paper", "paper_flat", "extended"]:
        """``"extended"`` when an extension is on; else ``"paper"`` for the literal reading (own encoder,
        per-step decoder input) and ``"paper_flat"`` for any other."""
        if self.extensions():
            return "extended"
        return "paper" if (self.encoder, self.decoder_input) == ("own", "per_step") else "paper_flat"

    @classmethod
    def paper_thresholds(cls, **overrides: Any) -> PnSConfig:
        """The thresholded variant of appendix Table 10: 20 m and ``[-90°, 90°]`` (extended form unless
        ``overrides`` say otherwise; ``PnSConfig.paper(max_distance=20.0, field_of_view=math.pi)`` is the
        paper form with the same filter)."""
        return cls(**{"max_distance": 20.0, "field_of_view": math.pi, **overrides})

    def replace(self, **changes: Any) -> PnSConfig:
        """A copy with ``changes`` applied (validated)."""
        return replace(self, **changes)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PnSConfig:
        """From :meth:`to_dict` output; fields missing from older dicts take the extended defaults."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise InputTypeError(f"unknown PnSConfig field(s) {unknown}; valid fields: {sorted(known)}")
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """Every field, except those of :data:`OMITTED_AT_DEFAULT` while they hold their default (so a
        configuration stored before such a field existed keeps the same dict, and a run the same key;
        :meth:`from_dict` restores the default)."""
        values = asdict(self)
        for name, default in OMITTED_AT_DEFAULT.items():
            if values.get(name) == default:
                del values[name]
        return values
