"""``train.compile``: the training model wrapped in ``torch.compile``; a backend that is not
there is a ConfigError, inductor without a C++ compiler falls back with a warning, and a
compiled run reaches the weights of the uncompiled one."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from test_training import _config, _weights, cache  # noqa: F401  (the tiny cache fixture)

from sammp_ext.errors import ConfigError
from sammp_ext.training import train
from sammp_ext.training import trainer as trainer_module
from sammp_ext.training.trainer import compiled

CPU = torch.device("cpu")


def test_an_unknown_backend_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="train.compile_backend: 'nope'.*expected one of"):
        compiled(torch.nn.Linear(2, 2), "nope", CPU)


def test_inductor_without_a_cpp_compiler_falls_back_with_a_warning(monkeypatch) -> None:
    monkeypatch.setattr(trainer_module.shutil, "which", lambda name: None)
    model = torch.nn.Linear(2, 2)
    with pytest.warns(UserWarning, match="needs a C\\+\\+ compiler.*uncompiled"):
        assert compiled(model, "inductor", CPU) is model


@pytest.mark.slow
def test_a_compiled_run_reaches_the_uncompiled_weights(cache: Path, tmp_path: Path) -> None:  # noqa: F811
    steps = ["train.epochs=1", "train.max_batches_per_epoch=3"]
    plain = train(_config(*steps), data=cache, out=tmp_path / "plain", progress=False)
    # aot_eager: dynamo's graph capture and AOT autograd, without a C++ compilation
    on = _config(*steps, "train.compile=true", 'train.compile_backend="aot_eager"')
    fast = train(on, data=cache, out=tmp_path / "compiled", progress=False)
    assert fast.steps == plain.steps == 3
    a, b = _weights(plain.run_dir / "last.pt"), _weights(fast.run_dir / "last.pt")
    for name in a:
        torch.testing.assert_close(b[name], a[name], atol=1e-5, rtol=1e-4, msg=name)
