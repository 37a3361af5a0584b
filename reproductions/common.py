"""The names the table scripts share, gathered from the modules that hold one idea each.

- :mod:`~pns_reproductions.provenance`: commit, clean tree, code version;
- :mod:`~pns_reproductions.flags`: the shared command-line flags and the clean-tree rule;
- :mod:`~pns_reproductions.budgets`: smoke / default / paper budgets and their ``TrainConfig``;
- :mod:`~pns_reproductions.forms`: the two PnS forms and the published baselines;
- :mod:`~pns_reproductions.commands`: every row as a ``pns train`` command;
- :mod:`~pns_reproductions.run_cache`: cached, resumable runs keyed by configuration and code version;
- :mod:`~pns_reproductions.measurements`: :class:`Measurement` (one configuration over its seeds), :class:`Row`;
- :mod:`~pns_reproductions.effects`: effects with CIs and verdicts, ``effects.json``, the README snippet;
- :mod:`~pns_reproductions.rendering`: :class:`Report` (``table<N>.md`` / ``.json``);
- :mod:`~pns_reproductions.datasets` and :mod:`~pns_reproductions.vehicle`: the data and the vehicle tables.

Training + evaluation always go through :func:`pns_plugin.engine.run.run_training`.
"""

from __future__ import annotations

from pns_reproductions.budgets import BUDGETS, Budget, resolve_budget, train_config
from pns_reproductions.datasets import (
    NO_HD_MAP_AV1,
    NOT_RUN_NO_NUSCENES,
    VEHICLE_PROTOCOL_AV1,
    eth_data,
    eth_ucy_available,
    vehicle_data,
)
from pns_reproductions.effects import Effect
from pns_reproductions.flags import (
    DEFAULT_RESULTS,
    DEFAULT_WORK,
    PNS_FORMS,
    data_root_or_none,
    make_parser,
    parse_args,
    provenance_stamp,
)
from pns_reproductions.forms import form_available, pns_config, published_gatraj_kwargs
from pns_reproductions.measurements import Measurement, NotRun, Row, fmt, measure, measure_specs, relative_change
from pns_reproductions.provenance import REPO_ROOT, code_version, git_commit, tree_state
from pns_reproductions.rendering import Report, base_setup, finish, percent_improvement_row
from pns_reproductions.run_cache import run_once
from pns_reproductions.vehicle import (
    DEFAULT_VEHICLE_BUDGET,
    EXTENDED_SUFFIX,
    VEHICLE_KS,
    Variant,
    add_vehicle_args,
    form_effects,
    laformer_spec,
    measure_laformer,
    mode_models,
    run_vehicle_variants,
    simple_vehicle_table,
    vehicle_parser,
    vehicle_setup,
    with_forms,
)

__all__ = [
    "REPO_ROOT", "DEFAULT_RESULTS", "DEFAULT_WORK", "VEHICLE_KS", "BUDGETS", "Budget", "Measurement", "Row", "Effect",
    "NotRun", "Report", "git_commit", "tree_state", "code_version", "make_parser", "parse_args", "resolve_budget",
    "train_config", "run_once", "measure", "measure_specs", "data_root_or_none", "vehicle_data", "laformer_spec",
    "measure_laformer", "eth_ucy_available", "eth_data", "VEHICLE_PROTOCOL_AV1", "NOT_RUN_NO_NUSCENES",
    "NO_HD_MAP_AV1", "fmt", "relative_change", "base_setup", "finish", "percent_improvement_row",
    "DEFAULT_VEHICLE_BUDGET", "Variant", "with_forms", "form_effects", "add_vehicle_args", "mode_models",
    "run_vehicle_variants", "simple_vehicle_table", "vehicle_parser", "vehicle_setup", "PNS_FORMS",
    "form_available", "pns_config", "published_gatraj_kwargs", "provenance_stamp", "EXTENDED_SUFFIX",
]
