"""``count_parameters``: the package's one parameter counter (totals and per-block breakdowns)."""

from __future__ import annotations

from torch import nn

__all__ = ["count_parameters"]


def count_parameters(module: nn.Module | None, *, trainable_only: bool = False, depth: int = 0) -> int | dict[str, int]:
    """Number of parameters of ``module``; with ``depth >= 1`` a per-block breakdown.

    Args:
        module: any ``nn.Module`` (``None`` counts as 0).
        trainable_only: count only parameters with ``requires_grad``.
        depth: 0 → one ``int``. 1 → ``{child: count, ..., "total": count}`` over the direct children
            (children without parameters are left out). 2 → additionally ``"child.grandchild"`` entries
            and ``"child.(own)"`` for parameters a child holds itself beside its own children.

    Returns:
        An ``int`` (``depth=0``) or a ``dict`` of counts with a ``"total"`` entry.
    """

    def numel(m: nn.Module | None, recurse: bool = True) -> int:
        if m is None:
            return 0
        return sum(p.numel() for p in m.parameters(recurse=recurse) if p.requires_grad or not trainable_only)

    if depth <= 0:
        return numel(module)
    counts: dict[str, int] = {}
    if module is not None:
        for name, child in module.named_children():
            n = numel(child)
            if not n:
                continue
            counts[name] = n
            if depth >= 2:
                for part, grandchild in child.named_children():
                    if numel(grandchild):
                        counts[f"{name}.{part}"] = numel(grandchild)
                own = numel(child, recurse=False)
                if own and any(True for _ in child.children()):
                    counts[f"{name}.(own)"] = own
    counts["total"] = numel(module)
    return counts
