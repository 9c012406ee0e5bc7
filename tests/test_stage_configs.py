"""Each stage's settings are one frozen dataclass (``jaxal.core.*_config``), and their defaults are written once:
configs/config.yaml lists every stage setting with the dataclass's default, a domain YAML's ``domain`` keys are its
Config's defaults, and a domain YAML's section overrides differ from the defaults they override. ``rules.split``
gives the kernels' Static and Hyper: the Hyper as float32 arrays of the config's values, the Static with the
config's static values under the kernel's names."""

from __future__ import annotations

import dataclasses
import os

import numpy as np
import pytest
from omegaconf import OmegaConf

from jaxal import config, registry, rules
from jaxal.core import irl_config, lscde_config, methods, reirl_config, vi_config
from tests.conftest import REPO

STAGES = {"lscde": lscde_config.LSCDEConfig, "reirl": reirl_config.REIRLConfig, "irl": irl_config.IRLConfig,
          "vi": vi_config.VIConfig}
DOMAINS = ("grid3d2d", "linkarms", "frozenlake", "mc2pendulum")


def _plain(value):
    """Tuples as lists and dataclasses as dicts, as YAML holds them."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {k: _plain(v) for k, v in dataclasses.asdict(value).items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _yaml(path: str) -> dict:
    return OmegaConf.to_container(OmegaConf.load(os.path.join(REPO, "configs", path)), resolve=True)


def _default(f: dataclasses.Field):
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()


def test_stage_configs__are_the_settings_sections():
    for name, cls in STAGES.items():
        assert config.SECTIONS[name] is cls
        assert isinstance(getattr(config.Settings(domain=None), name), cls)


def test_stage_configs__config_yaml_lists_every_stage_setting_at_its_default():
    top = _yaml("config.yaml")
    for section, cls in config.SECTIONS.items():
        written = top.get(section, {})
        fields = {f.name: f for f in dataclasses.fields(cls)}
        assert set(written) <= set(fields), (section, set(written) - set(fields))
        if section in STAGES:  # a stage's settings are all written down, where a reader looks for them
            assert set(written) == set(fields), (section, set(fields) - set(written))
        for key, value in written.items():
            assert value == _plain(_default(fields[key])), f"configs/config.yaml {section}.{key}={value!r}"


@pytest.mark.parametrize("domain", DOMAINS)
def test_stage_configs__a_domain_yaml_writes_its_defaults_and_overrides_only_what_differs(domain):
    data = _yaml(os.path.join("domain", f"{domain}.yaml"))
    fields = {f.name: f for f in dataclasses.fields(registry.get(domain).Config)}
    for key, value in data["domain"].items():
        if key != "name":
            assert value == _plain(_default(fields[key])), f"configs/domain/{domain}.yaml domain.{key}={value!r}"
    for section, values in data.items():
        if section == "domain":
            continue
        defaults = {f.name: _default(f) for f in dataclasses.fields(config.SECTIONS[section])}
        for key, value in values.items():
            assert value != _plain(defaults[key]), f"configs/domain/{domain}.yaml {section}.{key} overrides nothing"


def test_stage_configs__split_gives_the_kernels_static_and_float32_hyper():
    s = config.Settings(domain=None)
    static, hyper = rules.split(s.lscde, fold_size=7)
    assert static.fold_size == 7 and static.mask_heldout_centres == s.lscde.cv_mask_heldout_centres
    assert static.n_folds == s.lscde.n_folds and static.bandwidth == s.lscde.bandwidth
    np.testing.assert_array_equal(hyper.sigma_grid, np.asarray(s.lscde.sigma_grid, np.float32))
    assert hyper.sigma_grid.dtype == np.float32 and static.per_dim_step == s.lscde.per_dim_step
    assert static.per_dim_scale_range == s.lscde.per_dim_scale_range and not hasattr(hyper, "scale_grid")
    static, hyper = rules.split(s.reirl)
    assert (static.n_iters, static.tol, static.batch_layout) == (s.reirl.n_iters, s.reirl.tol, "auto")
    assert hyper.gamma.dtype == np.float32 and float(hyper.gamma) == np.float32(s.reirl.gamma)
    static, hyper = rules.split(s.irl, horizon=12)
    assert (static.horizon, static.n_iters, static.optimizer) == (12, s.irl.mce_n_iters, s.irl.mce_optimizer)
    assert hyper.epsilon is None and float(hyper.learning_rate) == np.float32(s.irl.mce_learning_rate)
    # every field is the kernel's, static or traced, or marked as read by the stage's caller (irl.solvers)
    for cls in (lscde_config.LSCDEConfig, reirl_config.REIRLConfig, irl_config.IRLConfig):
        static_names = {f.name for f in dataclasses.fields(cls.Static)}
        hyper_names = set(cls.Hyper._fields)
        for f in dataclasses.fields(cls):
            name = f.metadata[rules.KERNEL]
            if name is False:
                continue
            target = hyper_names if f.metadata[rules.TRACED] else static_names
            assert (f.name if name is True else name) in target, (cls.__name__, f.name)


def test_stage_configs__hypers_is_each_stages_hyper_in_the_runs_dtype():
    s = config.Settings(domain=None)
    hyp = config.hypers(s, np.float64)
    assert hyp.lscde.lambda_grid.dtype == np.float64 and float(hyp.reirl.epsilon) == s.reirl.epsilon
    assert float(hyp.irl.learning_rate) == s.irl.mce_learning_rate


def test_stage_configs__the_kernels_statics_default_to_the_configs():
    from jaxal.core import lscde, mce, reirl

    assert rules.static_part(lscde.LSCDEConfig(), fold_size=None) == lscde.LSCDEStatic()
    assert rules.static_part(reirl.REIRLConfig()) == reirl.REIRLStatic()
    assert rules.static_part(irl_config.IRLConfig(), horizon=5) == mce.MCEStatic(5)


def test_stage_configs__one_method_table_serves_the_batch_and_the_api():
    assert config.METHODS == methods.NAMES == tuple(methods.TABLE)
    assert methods.lookup("lscde") is methods.TABLE["Proposed"]
    assert methods.lookup("linear") is methods.TABLE["LinearRegression"]
    assert methods.uses(("Proposed", "Random"), baseline="random")
    assert not methods.uses(("Proposed",), baseline="optimal")
    with pytest.raises(ValueError, match="'Oracle'"):
        methods.lookup("Oracle")
