"""Fusion on simulated bags through the real detector.

* The thesis' chapter 5 scenario (four frames, three spheres, one half under a tree, a similar
  box that is not a target) through `atr simulate` + `atr detect --targets` (the thesis searches
  for spheres only, so the box is a *sphere* candidate) + `atr fuse` with every method: after
  fusing, the box is gone and the spheres remain.
* The three-UAV swarm (swarm3, shortened to its first seconds): the fused picture beats every
  single UAV, higher Pd at equal or fewer false alarms per frame, both scored per frame with the
  evaluation's matching (`test_fusion_helpers.single_vs_fused`), using the shipped
  config/fusion.yaml (its evidence calibration was fitted on other scenarios and another seed).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml
from test_fusion_helpers import load_truth, nearest, pd_fa, single_vs_fused
from test_fusion_offline import read_fused

from atr_ros.core.fusion import FusionParams
from atr_ros.core.models import load_targets
from atr_ros.sim import simulate
from atr_ros.sim.scenario import load_scenario
from atr_ros.tools import fuse
from atr_ros.tools.detect import main as detect_main
from atr_ros.tools.fuse import load_detection_frames, params_from_file

CH5 = "config/scenarios/ch5_four_frames.yaml"
SWARM = "config/scenarios/swarm3.yaml"
#: swarm3 shortened to its first seconds (3 UAVs x 3 Hz): the test's CPU budget on 2 cores
SWARM_SECONDS = 4.0


def sphere_only_files(tmp):
    """A targets file with config/targets.yaml's sphere only, and a fusion params file (the
    shipped config/fusion.yaml) that reads it, so class 0 is the sphere for both."""
    doc = yaml.safe_load(open("config/targets.yaml"))
    doc["targets"] = [t for t in doc["targets"] if t["name"] == "sphere"]
    targets = tmp / "spheres.yaml"
    targets.write_text(yaml.safe_dump(doc))
    params = yaml.safe_load(open("config/fusion.yaml"))
    params["/**"]["ros__parameters"]["targets_file"] = str(targets)
    params_path = tmp / "fusion_spheres.yaml"
    params_path.write_text(yaml.safe_dump(params))
    return str(targets), str(params_path)


@pytest.fixture(scope="module")
def ch5(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ch5")
    targets, params = sphere_only_files(tmp)
    sim, det = tmp / "ch5.mcap", tmp / "ch5_det.mcap"
    simulate(load_scenario(CH5), str(sim), progress=False)
    assert detect_main([str(sim), "-o", str(det), "--params", "config/detector.yaml", "--targets", targets,
                        "--quiet"]) == 0
    return str(sim), str(det), params


def per_frame_pairs(det: str, params: str, objects: dict, gate: float):
    """Per frame, per object: (z1, z2, declared) of the candidate nearest to it within `gate`,
    or None (no candidate: below the detector's T1, hidden, or out of view)."""
    rows = []
    for f in load_detection_frames([det], params_from_file(params)):
        row = {}
        for name, (x, y) in objects.items():
            d, i = nearest(f.records, x, y)
            row[name] = None if d > gate else (float(f.records["z1"][i]), float(f.records["z2"][i]),
                                               int(f.records["declared"][i]))
        rows.append(row)
    return rows


@pytest.mark.parametrize("method", ["geometric", "relative", "evidence"])
def test_ch5_simulated_box_gone_spheres_remain(ch5, tmp_path, method):
    sim, det, params = ch5
    _, scenario = load_truth(sim)
    sphere = load_targets(params_from_file(params).targets_file)[0]
    gate = 0.5 * sphere.longer_side + 1.0            # the evaluation's gate for a sphere
    spheres = {"abc"[k]: (float(t["x"]), float(t["y"])) for k, t in enumerate(scenario)}
    box = tuple(yaml.safe_load(open(CH5))["distractors"][0]["position"])
    rows = per_frame_pairs(det, params, {**spheres, "box": box}, gate)
    fmt = lambda v: "-" if v is None else f"({v[0]:.3f}, {v[1]:.3f}{', declared' if v[2] else ''})"
    print("\nper frame (z1, z2) of each object's candidate:")
    for k, row in enumerate(rows):
        print(f"  frame {k + 1}: " + "  ".join(f"{n} {fmt(v)}" for n, v in row.items()))
    # the single frames: the sphere templates fit the box (it passes T1 in every frame: a sphere
    # candidate, the thesis' false alarm a / label 3), the spheres are found
    assert len(rows) == 4 and all(r["box"] is not None for r in rows)
    assert all(r["a"] is not None for r in rows[:3]) and all(r["b"] is not None for r in rows)
    assert any(r["c"] is not None for r in rows)

    out = tmp_path / "fused.mcap"
    assert fuse.main([det, "-o", str(out), "--params", params, "--method", method, "--quiet"]) == 0
    final = read_fused(out)[-1][1]
    dec = final[final["declared"] == 1]
    found = {n: nearest(dec, *xy)[0] <= gate for n, xy in spheres.items()}
    print(f"{method}: fused declares {len(dec)}: spheres {found}, box {nearest(dec, *box)[0] <= gate}")
    assert nearest(dec, *box)[0] > gate, "the box false alarm survived the fusion"
    if method == "evidence":
        # sphere c is seen once (visible 0.72, z1 0.55) and then twice in view but below T1 (its
        # visible fraction 0.41 under the tree): two misses outweigh one weak hit, so the
        # log-odds method does not declare it (docs/fusion.md); a and b must stand
        assert found["a"] and found["b"]
        assert len(dec) == sum(found.values())
    else:
        assert all(found.values()), f"a sphere was lost: {found}"
        assert len(dec) == len(spheres)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("swarm")
    sim, det = tmp / "swarm3.mcap", tmp / "swarm3_det.mcap"
    scenario = dataclasses.replace(load_scenario(SWARM), duration_s=SWARM_SECONDS)
    simulate(scenario, str(sim), progress=False)
    assert detect_main([str(sim), "-o", str(det), "--params", "config/detector.yaml", "--quiet"]) == 0
    return str(sim), str(det)


def test_swarm_fused_beats_every_single_uav(swarm):
    sim, det = swarm
    truth, _ = load_truth(sim)
    models = load_targets("config/targets.yaml")
    params = params_from_file("config/fusion.yaml")
    frames = load_detection_frames([det], params)
    res = single_vs_fused(frames, truth, models, params)
    assert sorted(res) == ["/uav1", "/uav2", "/uav3"]
    lines = []
    for ns, r in sorted(res.items()):
        (pd_s, fa_s), (pd_f, fa_f) = pd_fa(r["single"]), pd_fa(r["fused"])
        lines.append(f"{ns}: single Pd {pd_s:.3f} FA/frame {fa_s:.3f} | fused ({params.method}) Pd {pd_f:.3f} "
                     f"FA/frame {fa_f:.3f} ({r['single'][3]} frames, {r['single'][1]} present)")
    print("\n" + "\n".join(lines))
    for ns, r in res.items():
        (pd_s, fa_s), (pd_f, fa_f) = pd_fa(r["single"]), pd_fa(r["fused"])
        # never worse on either, better on one where the UAV alone is not already perfect: higher
        # Pd at equal or fewer false alarms, or the same Pd with fewer false alarms (the pooled Pd
        # below must rise too)
        perfect = pd_s == 1.0 and fa_s == 0.0
        assert fa_f <= fa_s and pd_f >= pd_s and (pd_f > pd_s or fa_f < fa_s or perfect), lines
    total = [sum(r[k][i] for r in res.values()) for k in ("single", "fused") for i in range(4)]
    assert np.isfinite(total).all()
    assert total[4] / total[5] > total[0] / total[1]


def test_fit_evidence_on_the_swarm_bags(swarm, capsys):
    """`atr fuse --fit-evidence` labels the candidates against the truth and prints the constants."""
    sim, det = swarm
    params = "config/fusion.yaml"
    assert fuse.main([det, "--fit-evidence", "--truth", sim, "--params", params]) == 0
    out = capsys.readouterr().out
    lines = [line for line in out.splitlines()[2:] if not line.strip().startswith("#")]
    fitted = {line.split(":")[0].strip(): line.split(":")[1].strip() for line in lines}
    print(out)
    assert fitted.pop("statistic") == "score"          # the shipped config's evidence.statistic
    fitted = {k: float(v) for k, v in fitted.items()}
    assert {"score_offset", "score_slope", "p_detect"} <= set(fitted) <= \
        {"score_offset", "score_slope", "p_detect", "resolution_px", "resolution_slope"}
    # near the shipped constants, which were fitted on other scenarios and another seed
    shipped = FusionParams()
    assert abs(fitted["score_offset"] - shipped.evidence_score_offset) < 0.08
    assert fitted["score_slope"] > 5 and 0.5 <= fitted["p_detect"] <= 0.99
    with pytest.raises(SystemExit):           # one truth bag per detection bag
        fuse.main([det, "--fit-evidence", "--truth", sim, sim, "--params", params])
    assert fuse.main([det, "--fit-evidence", "--truth", det, "--params", params]) == 1     # not a simulated bag
