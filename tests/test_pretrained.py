"""Shipped models: each one listed loads from its checked file, matches its card and
forecasts a scene; a damaged, missing or unknown one is a clear error; the command line's
--model NAME is the run folder it stands for."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch

from sammp_ext.cli import main
from sammp_ext.data.cache import file_digest
from sammp_ext.data.dataset import SceneDataset
from sammp_ext.errors import SammpError
from sammp_ext.runs import load_trained
from sammp_ext.runs.checkpoint import CheckpointError, load_checkpoint
from sammp_ext.runs.pretrained import (
    INDEX,
    PretrainedModel,
    available,
    models_table,
    pretrained_path,
    slim_checkpoint,
    write_index,
)
from tests.small_run import small_run

ROOT = Path(__file__).resolve().parents[1]
CARDS = ROOT / "docs" / "models.md"


@pytest.fixture(scope="module")
def shipped(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A small run, its slim checkpoint listed in an index of its own: (index, run, cache)."""
    root = tmp_path_factory.mktemp("pretrained")
    run, cache = small_run(root)
    folder = root / "shipped"
    folder.mkdir()
    weights = slim_checkpoint(run, folder / "small.pt")
    model = PretrainedModel(
        name="small", file="small.pt", bytes=weights.stat().st_size,
        sha256=file_digest(weights), description='a "tiny" test model',
        trained_on="a synthetic road", card="small",
    )  # fmt: skip
    return write_index({"small": model}, folder / "models.toml"), run, cache


def test_a_slim_checkpoint_forecasts_as_its_run_does(shipped: tuple[Path, Path, Path]) -> None:
    index, run, cache = shipped
    path = pretrained_path("small", index)
    slim, full = load_checkpoint(path), load_checkpoint(run / "best.pt")
    assert slim.optimizer_state == {} and full.optimizer_state != {}
    assert path.stat().st_size < (run / "best.pt").stat().st_size
    batch = SceneDataset(cache, "test").__getitems__(list(range(4)))
    with torch.inference_mode():
        a, b = load_trained(path).model(batch), load_trained(run).model(batch)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert available(index)["small"].description == 'a "tiny" test model'  # quotes survive


def test_a_damaged_missing_or_unknown_model_is_refused(
    shipped: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    index, _, _ = shipped
    folder = tmp_path / "shipped"
    folder.mkdir()
    data = bytearray((index.parent / "small.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF  # one bit pattern changed, size kept
    (folder / "small.pt").write_bytes(bytes(data))
    copy = folder / "models.toml"
    copy.write_text(index.read_text())
    with pytest.raises(
        CheckpointError, match=r"small\.pt: the weights of shipped model 'small' are damaged"
    ):
        pretrained_path("small", copy)
    (folder / "small.pt").unlink()
    with pytest.raises(CheckpointError, match="are missing; reinstall"):
        pretrained_path("small", copy)
    with pytest.raises(SammpError, match=r"no shipped model 'large'; the shipped models: small"):
        pretrained_path("large", index)
    copy.write_text(index.read_text().replace("card =", "cards ="))
    with pytest.raises(SammpError, match=r"models\.small: missing key 'card'"):
        available(copy)


def test_model_name_on_the_command_line_is_its_checkpoint(
    shipped: tuple[Path, Path, Path], monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    index, run, cache = shipped
    monkeypatch.setattr("sammp_ext.runs.pretrained.INDEX", index)
    assert main(["models"]) == 0
    assert "| small | a synthetic road |" in capsys.readouterr().out
    by_name, by_run = tmp_path / "name.parquet", tmp_path / "run.parquet"
    common = ["--data", str(cache), "--split", "test", "--quiet"]
    assert main(["track", "--model", "small", *common, "--out", str(by_name)]) == 0
    assert main(["track", str(run / "best.pt"), *common, "--out", str(by_run)]) == 0
    import pyarrow.parquet as pq

    assert pq.read_table(by_name).equals(pq.read_table(by_run))
    capsys.readouterr()
    assert main(["track", str(run), "--model", "small", *common, "--out", str(by_name)]) == 2
    assert "give a run folder or --model NAME (one of them)" in capsys.readouterr().err
    assert main(["track", "--model", "nope", *common, "--out", str(by_name)]) == 2
    assert "no shipped model 'nope'" in capsys.readouterr().err


SHIPPED = list(available())


def test_the_list_of_shipped_models_is_the_folder() -> None:
    """Every checkpoint in the shipped folder is listed and every listed one is there."""
    on_disk = {p.name for p in INDEX.parent.glob("*.pt")}
    assert on_disk == {m.file for m in available().values()}
    assert models_table().count("\n") == 1 + len(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_loads_matches_its_card_and_forecasts(name: str) -> None:
    model = available()[name]
    trained = load_trained(pretrained_path(name))
    card = CARDS.read_text()
    section = re.search(rf"^## `{re.escape(name)}`\n(.*?)(?=^## |\Z)", card, re.M | re.S)
    assert section is not None, f"docs/models.md has no section for {name}"
    text = section.group(1)
    # the card is the section named after the model, and it names the file it describes
    assert model.card == name and model.sha256 in text
    config = trained.config
    for fact in (f"{config.scenes.rate_hz:g} Hz", f"{config.scenes.history} history points",
                 f"{config.scenes.future} future steps", f"`{config.model.frame}`"):  # fmt: skip
        assert fact in text, f"the card of {name} does not say {fact!r}"
    h, f = config.scenes.history, config.scenes.future
    g = torch.Generator().manual_seed(0)
    hist = torch.cumsum(torch.rand(1, 3, h, 2, generator=g) + torch.tensor([0.0, 2.0]), 2)
    lanes = None
    lane_mask = None
    if config.model.lanes:
        lanes = torch.stack([torch.stack([torch.full((8,), x), torch.linspace(-20, 60, 8)], -1)
                             for x in (-3.5, 0.0, 3.5)])[None]  # fmt: skip
        lane_mask = torch.ones(1, 3, 8, dtype=torch.bool)
    with torch.inference_mode():
        out = trained.model.forecast(
            hist - hist[:, :1, -1:], torch.ones(1, 3, h, dtype=torch.bool),
            torch.ones(1, 3, dtype=torch.bool), lanes, lane_mask,
        )  # fmt: skip
    assert out.shape[:3] == (1, 3, f) and torch.isfinite(out).all()


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_model_forecasts_world_tracks_through_the_forecaster(name: str) -> None:
    from sammp_ext.inference import Forecaster

    forecaster = Forecaster.from_pretrained(name)
    # three vehicles driving along +y in three lanes 3.7 m apart, at 10, 12 and 14 m/s, 5 Hz
    t = np.arange(16, dtype=float)
    x, y0, step = (
        np.array([0.0, 3.7, -3.7]),
        np.array([100.0, 120.0, 85.0]),
        np.array([2, 2.4, 2.8]),
    )
    tracks = np.stack([np.stack([np.full(16, x[i]), y0[i] + t * step[i]], -1) for i in range(3)])
    final = forecaster.predict(tracks).mixtures[0, -1]  # the ego's (M, 6) at 5 s
    mean = (final[:, 5:6] * final[:, :2]).sum(0)
    assert final.shape[0] == forecaster.config.model.n_mix
    # the mixture's mean: ahead by more than half of constant velocity's 50 m, in its lane
    assert mean[1] - tracks[0, -1, 1] > 25.0 and abs(mean[0]) < 1.85
