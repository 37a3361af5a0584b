"""attach/detach round trips, the pluggy registry (real entry points), and clear errors on misuse."""

import copy
import importlib.util
import pickle
import re
import runpy
import sys
import textwrap
from pathlib import Path

import pytest
import torch
from torch import nn

import pns_plugin
from pns_plugin import AttachError, PnSConfig, UnknownModelError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "custom_adapter.py"


def example_module():
    """The example imported as a real module (``custom_adapter``), so its classes pickle."""
    if "custom_adapter" not in sys.modules:
        spec = importlib.util.spec_from_file_location("custom_adapter", EXAMPLE)
        module = importlib.util.module_from_spec(spec)
        sys.modules["custom_adapter"] = module
        spec.loader.exec_module(module)
    return vars(sys.modules["custom_adapter"])


def batch():
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(3, 4, 8, 2, generator=g).cumsum(2)
    future = torch.randn(3, 12, 2, generator=g).cumsum(1)
    mask = torch.tensor([[True, True, True, False], [True, False, False, False], [True, True, True, True]])
    return obs, mask, future


@pytest.fixture
def tiny(monkeypatch):
    """The README's TinyPredictor and its plugin, registered at run time."""
    ns = example_module()
    plugin = ns["TinyPlugin"]()
    pns_plugin.register(plugin, name="tiny-runtime")
    yield ns
    pns_plugin.unregister(name="tiny-runtime")


def test_readme_worked_example_is_the_example_file_and_runs():
    readme = (ROOT / "docs" / "adapters.md").read_text()  # linked from the README's first screen
    block = re.search(r"<!-- example: custom-adapter -->\s*```python\n(.*?)```", readme, re.S)
    assert block, "docs/adapters.md must contain the worked adapter example"
    assert block.group(1).strip() == EXAMPLE.read_text().strip()
    out = runpy.run_path(str(EXAMPLE), run_name="__main__")
    assert out["trace"].probs.shape[1] == 12


def test_attach_in_place_registers_submodule(tiny):
    model = tiny["TinyPredictor"]()
    n_before = sum(p.numel() for p in model.parameters())
    same = pns_plugin.attach(model, top_k=3)
    assert same is model and isinstance(model.pns, pns_plugin.PnSModule)
    assert model.pns.config.top_k == 3 and model.pns.config.loss_weight == 0.5
    n_pns = sum(p.numel() for p in model.pns.parameters())
    assert sum(p.numel() for p in model.parameters()) == n_before + n_pns
    new_keys = set(model.state_dict()) - set(tiny["TinyPredictor"]().state_dict())
    assert new_keys and all(k.startswith("pns.") for k in new_keys)
    assert set(pns_plugin.pns_state_dict(model)) == new_keys
    model.to(torch.float64)
    assert all(p.dtype == torch.float64 for p in model.pns.parameters())


def test_attach_forward_detach_round_trip(tiny):
    obs, mask, future = batch()
    torch.manual_seed(0)
    model = tiny["TinyPredictor"]().eval()
    before = model(obs, mask, future)
    pns_plugin.attach(model)
    model.train()
    out = model(obs, mask, future)
    trace = pns_plugin.pns_output(model)
    assert out["loss"].dim() == 0 and torch.isfinite(out["loss"])
    assert trace.labels.shape == (3, 12) and trace.loss is not None
    plain = model.decoder.loc  # the loss includes λ·L_PnS
    out["loss"].backward()
    assert all(p.grad is not None for p in model.pns.parameters())
    assert plain.weight.grad is not None
    pns_plugin.detach(model)
    assert not pns_plugin.is_attached(model) and not hasattr(model, "pns")
    assert "forward" not in model.__dict__ and "forward" not in model.decoder.__dict__
    model.eval()
    after = model(obs, mask, future)
    for key in ("loc", "scale", "pi", "loss"):
        assert torch.equal(after[key], before[key])


def test_loss_includes_weighted_pns_term(tiny):
    obs, mask, future = batch()
    model = pns_plugin.attach(tiny["TinyPredictor"](), loss_weight=0.0)
    out0 = model(obs, mask, future)
    lam = 0.7
    model.pns.config = PnSConfig(loss_weight=lam)  # same PnS weights, only λ changes
    out1 = model(obs, mask, future)
    trace = pns_plugin.pns_output(model)
    assert torch.allclose(out1["loss"] - out0["loss"], lam * trace.loss, atol=1e-5)


def test_direct_forward_calls_are_covered(tiny):
    """Backbones that call ``self.decoder.forward(h)`` bypass forward hooks; PnS must still run."""
    TinyPredictor = tiny["TinyPredictor"]

    class Direct(TinyPredictor):
        def forward(self, obs, agent_mask, future=None):
            b, a, t, _ = obs.shape
            _, h = self.encoder.forward(obs.reshape(b * a, t, 2))
            loc, scale, pi = self.decoder.forward(h[-1].view(b, a, -1)[:, 0])
            return {"loc": loc}

    obs, mask, future = batch()
    torch.manual_seed(0)
    model = pns_plugin.attach(Direct()).eval()
    called = pns_plugin.attach(TinyPredictor()).eval()  # the same weights, reached through module calls
    called.load_state_dict(model.state_dict())
    plain = TinyPredictor().eval()
    plain.load_state_dict({k: v for k, v in model.state_dict().items() if not k.startswith("pns.")})
    with torch.no_grad():
        direct_loc = model(obs, mask, future)["loc"]
        direct = pns_plugin.pns_output(model)
        called_loc = called(obs, mask, future)["loc"]
        reference = pns_plugin.pns_output(called)
        plain_loc = plain(obs, mask, future)["loc"]
    # PnS ran on the direct calls exactly as on module calls: same pairs, logits, labels and decoder input ...
    assert direct is not reference and torch.equal(direct.edges.candidate_index, reference.edges.candidate_index)
    assert torch.equal(direct.logits, reference.logits) and torch.equal(direct.labels, reference.labels)
    assert (direct.labels >= 0).any() and torch.equal(direct.fused, reference.fused)
    # ... and its fused encoding reached the decoder: the prediction is the attached one, not the plain one
    assert torch.equal(direct_loc, called_loc) and not torch.allclose(direct_loc, plain_loc)


def test_deepcopy_and_pickle_keep_a_working_attached_model(tiny):
    obs, mask, future = batch()
    model = pns_plugin.attach(tiny["TinyPredictor"]()).eval()
    twin = copy.deepcopy(model)
    assert torch.equal(model(obs, mask)["loc"], twin(obs, mask)["loc"])
    assert pns_plugin.pns_output(twin) is not pns_plugin.pns_output(model)
    pns_plugin.detach(twin)
    assert pns_plugin.is_attached(model)  # the original is untouched
    assert pickle.loads(pickle.dumps(model)) is not None


def test_double_attach_detach_plain_and_name_clash(tiny):
    model = pns_plugin.attach(tiny["TinyPredictor"]())
    with pytest.raises(AttachError, match="already attached"):
        pns_plugin.attach(model)
    pns_plugin.detach(model)
    with pytest.raises(AttachError, match="not attached"):
        pns_plugin.detach(model)
    clash = tiny["TinyPredictor"]()
    clash.pns = nn.Linear(1, 1)
    with pytest.raises(AttachError, match="already has an attribute 'pns'"):
        pns_plugin.attach(clash)


def test_fusion_site_outside_the_model_forward_is_an_error(tiny):
    model = pns_plugin.attach(tiny["TinyPredictor"]())
    with pytest.raises(AttachError, match="outside the forward"):
        model.decoder(torch.randn(2, 32))


def test_unknown_model_names_registered_adapters(tiny):
    with pytest.raises(UnknownModelError, match=r"(?s)Registered adapters: .*tiny.*entry-points\.pns_plugin"):
        pns_plugin.attach(nn.Linear(2, 2))
    names = [info.name for info in pns_plugin.list_adapters()]
    assert "tiny" in names


def test_attach_by_adapter_name(tiny):
    model = pns_plugin.attach(tiny["TinyPredictor"](), adapter="tiny")
    assert pns_plugin.is_attached(model)
    with pytest.raises(UnknownModelError, match="no adapter named 'nope'"):
        pns_plugin.attach(tiny["TinyPredictor"](), adapter="nope")


def test_real_entry_point_of_an_installed_package(tmp_path, monkeypatch):
    """A tiny distribution with an entry point in group ``pns_plugin`` is found without register()."""
    pkg = tmp_path / "tiny_pns_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(EXAMPLE.read_text().split('if __name__ == "__main__":')[0] + textwrap.dedent("""
        _plugin = TinyPlugin()
        pns_get_adapter = _plugin.pns_get_adapter
        pns_adapter_info = _plugin.pns_adapter_info
    """))
    dist = tmp_path / "tiny_pns_pkg-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: tiny-pns-pkg\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[pns_plugin]\ntiny_ep = tiny_pns_pkg\n")
    (dist / "RECORD").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delenv("PNS_PLUGIN_DISABLE_AUTOLOAD", raising=False)
    try:
        pns_plugin.reload_plugins()
        import tiny_pns_pkg

        assert "tiny_ep" in dict(pns_plugin.get_plugin_manager().list_name_plugin())
        obs, mask, future = batch()
        model = tiny_pns_pkg.TinyPredictor().eval()
        before = model(obs, mask)["loc"]
        pns_plugin.attach(model)
        model(obs, mask, future)["loss"].backward()
        pns_plugin.detach(model)
        assert torch.equal(model(obs, mask)["loc"], before)
    finally:
        sys.modules.pop("tiny_pns_pkg", None)
        monkeypatch.undo()
        pns_plugin.reload_plugins()


def test_import_has_no_heavy_side_effects():
    import subprocess

    heavy = "('torch_geometric', 'nuscenes', 'matplotlib', 'backbones')"
    code = f"import sys, pns_plugin; print([m for m in {heavy} if m in sys.modules])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
