"""Every output option of every command is checked before any work (issue 23): an output that
cannot be written is a one-line error naming the option, the path and why, exit code 2, no
traceback, nothing written. The commands and their output options are read from the parser
itself, so that a new command or option cannot escape."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sammp_ext import cli
from sammp_ext.errors import SammpError
from sammp_ext.io import check_output

REPO = Path(__file__).resolve().parents[1]


def _subcommands_of(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _subcommands() -> dict[str, argparse.ArgumentParser]:
    return _subcommands_of(cli.build_parser())


def _looks_like_output(action: argparse.Action) -> bool:
    """An option that names where a command writes: --out, --output, --out-dir ..."""
    return any(s.startswith(("--out", "--output", "--write")) for s in action.option_strings)


def _output_options() -> list[tuple[str, argparse.Action, bool]]:
    """(command, action, folder) of every output option of the parser."""
    found = []
    for name, parser in _subcommands().items():
        declared = {o.dest: o for o in parser.get_default("outputs") or ()}
        for action in parser._actions:
            if _looks_like_output(action):
                assert action.dest in declared, (
                    f"sammp-ext {name} {action.option_strings[0]}: add it with cli._add_out, "
                    "so that main checks it before the command runs"
                )
                found.append((name, action, declared[action.dest].folder))
    return found


OUTPUTS = _output_options()


def _argv(command: str, out: str) -> list[str]:
    """``command`` with a dummy value for every required argument (inputs that do not exist:
    the output check comes first) and ``--out out``."""
    argv = [command]
    for action in _subcommands()[command]._actions:
        if action.option_strings and (not action.required or _looks_like_output(action)):
            continue
        if action.nargs in ("*", "?") or isinstance(action, argparse._HelpAction):
            continue
        value = str(action.choices[0]) if action.choices else "1"
        if action.type is Path:
            value = "missing-input"
        argv += [*action.option_strings[:1], value]
    return [*argv, "--out", out]


def test_every_command_that_writes_has_its_output_checked() -> None:
    names = {name for name, _, _ in OUTPUTS}
    # the commands of the brief that have an output option; more may come, none may go
    assert names >= {"simulate", "calibrate", "prepare", "stats", "train", "track", "plot",
                     "predict", "ablate", "demo", "config-reference"}  # fmt: skip


def _unwritable(kind: str, tmp_path: Path) -> tuple[str, str]:
    """An output path of ``kind`` and what the error must say about it."""
    (tmp_path / "afile").write_text("mine\n")
    if kind == "under-a-file":
        return "afile/out.parquet", "lies under the file afile"
    if kind == "proc":  # the issue's case: no file can be created in /proc, even by root
        return "/proc/sammp-x/out.parquet", "cannot create a file in /proc"
    if os.geteuid() == 0:
        pytest.skip("root may write in a read-only folder")
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    return "locked/out.parquet", "cannot create a file in locked (Permission denied)"


@pytest.mark.parametrize("kind", ["under-a-file", "proc", "read-only"])
@pytest.mark.parametrize(
    "command, option", [(n, a.option_strings[0]) for n, a, _ in OUTPUTS], ids=lambda v: str(v)
)
def test_an_unwritable_output_is_one_line_before_any_work(
    command: str,
    option: str,
    kind: str,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    out, said = _unwritable(kind, tmp_path)
    monkeypatch.chdir(tmp_path)
    ran = []
    build = cli.build_parser

    def no_work_parser() -> argparse.ArgumentParser:
        parser = build()
        for sub in _subcommands_of(parser).values():
            sub.set_defaults(handler=lambda args: ran.append(args.command) or 0)
        return parser

    monkeypatch.setattr(cli, "build_parser", no_work_parser)
    code = cli.main(_argv(command, out))
    captured = capsys.readouterr()
    assert not ran, f"sammp-ext {command} ran with an unwritable {option} {out}"
    assert code == 2
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"sammp-ext {command}: error: {option} {out}: {said}"), lines[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["afile", *(["locked"] if kind == "read-only" else [])]
    )
    assert (tmp_path / "afile").read_text() == "mine\n"


@pytest.mark.parametrize(
    "argv, said",
    [
        (["predict", "run", "--tracks", "t.csv", "--out", "/proc/x.parquet"],
         "--out /proc/x.parquet: cannot create a file in /proc"),
        (["track", "run", "--data", "cache", "--out", "somefile.txt/out.parquet"],
         "--out somefile.txt/out.parquet: lies under the file somefile.txt"),
        (["simulate", "--out", "somefile.txt"], "--out somefile.txt: is a file"),
        (["config-reference", "--out", "."], "--out .: is a folder"),
    ],
)  # fmt: skip
def test_the_issue_cases_end_without_a_traceback(
    argv: list[str], said: str, tmp_path: Path
) -> None:
    (tmp_path / "somefile.txt").write_text("mine\n")
    result = subprocess.run(
        [sys.executable, "-m", "sammp_ext", *argv], capture_output=True, text=True, cwd=tmp_path,
        env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert result.returncode == 2, result.stderr
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"sammp-ext {argv[0]}: error: {said}"), line
    kind = "folder" if argv[0] == "simulate" else "file"
    assert line.endswith(f"expected an output {kind} in a folder you can write"), line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["somefile.txt"]


def test_outputs_read_from_a_config_are_checked(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Without --out, train writes to train.out/NAME and prepare to data.cache: checked too,
    once the config is read, before any work."""
    (tmp_path / "afile").write_text("mine\n")
    monkeypatch.chdir(tmp_path)
    tiny = str(REPO / "configs" / "tiny.toml")
    for argv, said in (
        (["train", tiny, "--set", "train.out=afile"], "lies under the file afile"),
        (["prepare", "--source", "tracks", "--raw", "x.csv", "--set", "data.cache=afile/c"],
         "data.cache afile/c: lies under the file afile"),
    ):  # fmt: skip
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert len(err.splitlines()) == 1 and said in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]


def test_prepare_verify_reads_its_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """With --verify, prepare's --out is the cache checked, not an output: a missing cache is
    the verifier's error, not the output check's."""
    code = cli.main(["prepare", "--verify", "--out", str(tmp_path / "nothing")])
    err = capsys.readouterr().err
    assert code == 2 and "expected an output folder" not in err, err


def test_check_output_accepts_what_can_be_written(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    assert check_output(tmp_path / "new" / "deep" / "f.parquet", "--out", folder=False)
    assert check_output(tmp_path / "new" / "deep", "--out", folder=True)
    assert check_output(tmp_path, "--out", folder=True)
    assert check_output(tmp_path / "afile", "--out", folder=False)  # replaced atomically
    assert check_output("relative.parquet", "--out", folder=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # the probe is removed
    with pytest.raises(SammpError, match=r"^--out .*afile: is a file; expected an output folder"):
        check_output(tmp_path / "afile", "--out", folder=True)
