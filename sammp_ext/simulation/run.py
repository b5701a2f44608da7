"""Running SUMO on a network and routes: one subprocess, FCD written directly as parquet.

Lane changes are LC2013's continuous manoeuvres (``--lanechange.duration``): the vehicle
moves sideways at constant speed (lane width / duration) and its FCD ``lane`` switches
when it crosses the lane border, so the recorded lane is always the lane it is in.
The sublane model (SL2015, ``simulation.lateral_resolution_m`` > 0) is an option, not the
default: it was 8x slower on ngsim-like and braked hard in the weave; it lets vehicles move
within their lane (``lc_sigma``: lateral imperfection), which NGSIM's drivers do and
lane-centred LC2013 does not (its lane changes then take SL2015's lateral speed, not
``lanechange.duration``).
Teleports are disabled (a teleport would be a jump in a track) and collisions only warn.
"""

from __future__ import annotations

import os
import re
import subprocess
import xml.etree.ElementTree as ET
from pathlib import Path

from sammp_ext.config import GENERATED_SCENARIOS, SimulationConfig
from sammp_ext.data.sources.sumo_format import FCD_FILE
from sammp_ext.io import atomic_path
from sammp_ext.progress import progress_bar
from sammp_ext.simulation.binaries import SumoError, find_binary, sumo_env

STEP_S = 0.1
# Junctions without teleports can lock for good (a vehicle that entered a junction it cannot
# leave blocks its foes, who block it back): on the generated roads a vehicle stopped in a
# junction for 15 s is ignored by its foes, and a driver waiting at a yield line takes gaps
# that grow smaller after 30 s of waiting (SUMO's impatience), as a queue of real drivers does.
GENERATED_ROAD_OPTIONS = ["--ignore-junction-blocker", "15", "--time-to-impatience", "30"]
LOG_FILE = "sumo.log"
STATISTICS_FILE = "statistics.xml"
_STEP = re.compile(rb"Step #(\d+(?:\.\d+)?)")


def end_time(config: SimulationConfig) -> float:
    """Simulation end [s]: warm-up plus recorded time, on the 0.1 s step grid."""
    return round((config.warmup_s + config.seconds) / STEP_S) * STEP_S


def sumo_arguments(net: str, routes: str, fcd: str, config: SimulationConfig) -> list[str]:
    """SUMO's options (file names relative to the output folder, where SUMO runs)."""
    return [
        "--net-file", net,
        "--route-files", routes,
        "--begin", "0",
        "--end", f"{end_time(config):.1f}",
        "--step-length", f"{STEP_S}",
        "--seed", str(config.seed),
        "--time-to-teleport", "-1",
        "--collision.action", "warn",
        "--device.fcd.begin", f"{round(config.warmup_s / STEP_S) * STEP_S:.1f}",
        "--fcd-output", fcd,
        "--fcd-output.attributes", "id,x,y,type,lane",
        "--output.column-header", "plain",
        "--statistic-output", STATISTICS_FILE,
        "--log", LOG_FILE,
        "--xml-validation", "never",
        "--duration-log.statistics", "true",
        *(GENERATED_ROAD_OPTIONS if config.scenario in GENERATED_SCENARIOS else []),
        # the sublane model moves vehicles sideways by its own lateral speed; SUMO takes
        # one of the two options only
        *(
            ["--lateral-resolution", f"{config.lateral_resolution_m:g}"]
            if config.lateral_resolution_m > 0
            else ["--lanechange.duration", f"{config.lane_change_duration_s:g}"]
        ),
    ]  # fmt: skip


def _log_tail(out: Path) -> str:
    try:
        return (out / LOG_FILE).read_text(errors="replace")[-2000:]
    except OSError:
        return "(no log)"


def run_sumo(
    net: Path, routes: Path, config: SimulationConfig, out: Path, *, progress: bool = True
) -> Path:
    """Run SUMO in ``out``; return ``out/fcd.parquet`` (written through a temporary name)."""
    # SUMO picks the output format from the extension
    with atomic_path(out / FCD_FILE, suffix=".parquet") as tmp:
        returncode = _sumo_with_progress(net, routes, tmp.name, config, out, progress)
        if returncode != 0 or tmp.stat().st_size == 0:
            raise SumoError(
                f"sumo failed in {out} (exit {returncode}); {LOG_FILE}:\n{_log_tail(out)}"
            )
    return out / FCD_FILE


def _sumo_with_progress(
    net: Path, routes: Path, fcd_name: str, config: SimulationConfig, out: Path, progress: bool
) -> int:
    """SUMO's exit status, its simulated seconds shown on a progress bar."""
    args = sumo_arguments(net.name, routes.name, fcd_name, config)
    # SUMO's step log comes through a pipe in 4 kB blocks (~45 lines): log every second.
    args += ["--step-log.period", "10"] if progress else ["--no-step-log", "true"]
    total = end_time(config)
    with (
        subprocess.Popen(
            [str(find_binary("sumo")), *args],
            cwd=out,
            env=sumo_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
        ) as proc,
        progress_bar(
            total=round(total),
            unit="s",
            desc=f"SUMO {config.scenario}",
            disable=not progress,
            leave=False,
        ) as bar,
    ):
        assert proc.stdout is not None
        while chunk := os.read(proc.stdout.fileno(), 65536):
            steps = _STEP.findall(chunk)
            if steps:
                bar.update(min(round(float(steps[-1])), bar.total) - bar.n)
        returncode = proc.wait()
        bar.update(bar.total - bar.n)
    return returncode


def read_statistics(out: Path) -> dict[str, dict[str, float]]:
    """SUMO's ``statistics.xml`` as {element: {attribute: number}} (vehicles, teleports ...)."""
    path = out / STATISTICS_FILE
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as exc:
        raise SumoError(f"{path}: cannot read SUMO's statistics: {exc}") from exc
    stats: dict[str, dict[str, float]] = {}
    for element in root:
        values = {}
        for key, value in element.attrib.items():
            try:
                values[key] = float(value)
            except ValueError:
                continue
        stats[element.tag] = values
    return stats
