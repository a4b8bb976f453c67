"""Write the corpus of bad sweep files used by ``tests/scenarios/test_sweep_bad_inputs.py``.

Run ``python tests/bad_inputs/sweeps/make_sweep_corpus.py`` from the repository root to regenerate
it. Each file is a valid small sweep with one thing broken; ``cases.json`` lists, for each file,
the fragments the one-line error of ``mvmpc sweep FILE --out DIR`` must contain (the file name, the
field and what is allowed).
"""

from __future__ import annotations

import json
from pathlib import Path

HERE = Path(__file__).resolve().parent

VALID = """name: ok
seed: 1
n_samples: 2
duration_s: 100
operating_points: [7am]
strategies: [qu_eu]
plant: quasi_static
disturbances:
  - {kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1, 3.5]}, t_s: {uniform: [10, 90]}}
"""

# file name -> (content, fragments the error must contain)
CASES: dict[str, tuple[str, list[str]]] = {
    "empty.yaml": ("", ["empty.yaml", "empty"]),
    "not_a_mapping.yaml": ("- 1\n- 2\n", ["not_a_mapping.yaml", "mapping"]),
    "malformed.yaml": ("name: [unclosed\nseed: 1\n", ["malformed.yaml", "malformed YAML"]),
    "duplicate_key.yaml": (VALID + "seed: 2\n", ["duplicate_key.yaml", "duplicate key"]),
    "unknown_field.yaml": (VALID + "workers: 4\n", ["unknown_field.yaml", "workers",
                                                     "unknown field"]),
    "missing_seed.yaml": (VALID.replace("seed: 1\n", ""), ["missing_seed.yaml", "seed",
                                                             "missing"]),
    "seed_negative.yaml": (VALID.replace("seed: 1", "seed: -3"), ["seed_negative.yaml", "seed",
                                                                   "[0, inf)"]),
    "seed_text.yaml": (VALID.replace("seed: 1", 'seed: "one"'), ["seed_text.yaml", "seed",
                                                                  "integer"]),
    "n_samples_zero.yaml": (VALID.replace("n_samples: 2", "n_samples: 0"),
                            ["n_samples_zero.yaml", "n_samples", "[1, 100000]"]),
    "duration_negative.yaml": (VALID.replace("duration_s: 100", "duration_s: -5"),
                               ["duration_negative.yaml", "duration_s", "(0, 86400]"]),
    "unknown_hour.yaml": (VALID.replace("[7am]", "[7am, 9am]"),
                          ["unknown_hour.yaml", "operating_points[1]", "'1am'"]),
    "no_hours.yaml": (VALID.replace("[7am]", "[]"), ["no_hours.yaml", "operating_points"]),
    "unknown_strategy.yaml": (VALID.replace("[qu_eu]", "[qu_eu, mpc_magic]"),
                              ["unknown_strategy.yaml", "strategies[1]", "mpc_magic",
                               "mpc_exact"]),
    "excluded_strategy.yaml": (VALID.replace("[qu_eu]", "[mpc_scheduled]"),
                               ["excluded_strategy.yaml", "strategies[0]", "not offered"]),
    "duplicate_strategy.yaml": (VALID.replace("[qu_eu]", "[qu_eu, qu_eu]"),
                                ["duplicate_strategy.yaml", "strategies", "twice"]),
    "unknown_plant.yaml": (VALID.replace("quasi_static", "ode45"),
                           ["unknown_plant.yaml", "plant", "'rms' or 'quasi_static'"]),
    "unknown_base.yaml": (VALID + "base_disturbances: experiment3\n",
                          ["unknown_base.yaml", "base_disturbances", "experiment1"]),
    "unknown_kind.yaml": (VALID.replace("kind: dg_step", "kind: dg_jump"),
                          ["unknown_kind.yaml", "disturbances[0].kind", "dg_step"]),
    "unknown_dg.yaml": (VALID.replace("[DG5, DG8]", "[DG5, DG18]"),
                        ["unknown_dg.yaml", "disturbances[0].dg[1]", "DG18"]),
    "unknown_load.yaml": (VALID.replace(
        "{kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1, 3.5]}",
        "{kind: load_scale, load: N99, factor: {uniform: [0.5, 2]}"),
        ["unknown_load.yaml", "disturbances[0].load", "N99"]),
    "final_mw_above_rating.yaml": (VALID.replace("[1, 3.5]", "[1, 9]"),
                                   ["final_mw_above_rating.yaml", "disturbances[0].final_mw",
                                    "6.875"]),
    "time_outside_run.yaml": (VALID.replace("[10, 90]", "[10, 150]"),
                              ["time_outside_run.yaml", "disturbances[0].t_s", "[0, 100]"]),
    "uniform_reversed.yaml": (VALID.replace("[10, 90]", "[90, 10]"),
                              ["uniform_reversed.yaml", "disturbances[0].t_s.uniform",
                               "lo <= hi"]),
    "uniform_one_value.yaml": (VALID.replace("[10, 90]", "[10]"),
                               ["uniform_one_value.yaml", "disturbances[0].t_s",
                                "two numbers"]),
    "unbounded_normal_time.yaml": (VALID.replace("{uniform: [10, 90]}", "{normal: [50, 10]}"),
                                   ["unbounded_normal_time.yaml", "disturbances[0].t_s",
                                    "min and max"]),
    "unknown_distribution.yaml": (VALID.replace("{uniform: [1, 3.5]}", "{gauss: [2, 1]}"),
                                  ["unknown_distribution.yaml", "disturbances[0].final_mw",
                                   "uniform"]),
    "probability_above_one.yaml": (VALID.replace("t_s: {uniform: [10, 90]}}",
                                                 "t_s: {uniform: [10, 90]}, probability: 2}"),
                                   ["probability_above_one.yaml", "disturbances[0].probability",
                                    "[0, 1]"]),
    "negative_factor.yaml": (VALID.replace(
        "{kind: dg_step, dg: [DG5, DG8], final_mw: {uniform: [1, 3.5]}",
        "{kind: load_scale, load: N08, factor: -1"),
        ["negative_factor.yaml", "disturbances[0].factor", "[0, inf]"]),
    "bad_name.yaml": (VALID.replace("name: ok", "name: my sweep"),
                      ["bad_name.yaml", "name", "letters"]),
}


def main() -> None:
    cases = []
    for name, (text, expect) in CASES.items():
        (HERE / name).write_text(text, encoding="utf-8")
        cases.append({"file": name, "expect": expect})
    (HERE / "cases.json").write_text(json.dumps(cases, indent=1, ensure_ascii=False) + "\n",
                                     encoding="utf-8")
    print(f"wrote {len(cases)} bad sweep files to {HERE}")


if __name__ == "__main__":
    main()
