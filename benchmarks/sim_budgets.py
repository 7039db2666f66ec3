"""What benchmarks/sim_table.py can run: its budgets (demos, model, steps, evaluation
episodes, shifts) and its named training runs (a method with flags, steps, the seed row it
pools into). Data only; sim_table.py records, trains, evaluates and writes the tables.

A run's key is built from its training values here (the bpp-train arguments: method,
preset, steps, the run's and the budget's flags), so changing one makes a new run of that
name: sim_table sets the old one aside and trains again (tests/trainer/test_sim_budgets.py
pins every key). The recording values (`styles`, `appearance`, `image_size`, `record_n`)
re-record a budget's demos but are not in its runs' keys: budgets that share a work folder
must record alike.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import shift_report

METHODS = ("current", "naive", "ptp", "bpp", "oracle")
SIM_TASKS = (
    "fixed_password",
    "variable_password",
    "ingredient_insertion",
    "drawer_search",
    "fixed_password_layout",  # a control, not the paper's task
    "ingredient_insertion_easy",  # a variant, not the paper's task
)
TINY_MODEL = [
    "--image-size", "48", "--chunk", "16", "--encoder-width", "8", "--d-model", "32",
    "--layers", "1", "--heads", "2", "--batch-size", "8", "--warmup-steps", "2",
]  # fmt: skip


@dataclass(frozen=True)
class Budget:
    demos: int
    image_size: int
    episodes: int
    preset: str = "small"
    steps: int | None = None
    train_flags: tuple[str, ...] = ()
    eval_flags: tuple[str, ...] = ()
    gate: bool = True
    #: `bpp-sim record --styles`; None: bpp-sim's default (the training mix).
    styles: str | None = "original"
    #: `bpp-eval --shift` values each run is evaluated on.
    shifts: tuple[str, ...] = ("none",)
    #: Runs when --runs is not given; None: every run but the optional ones.
    runs: tuple[str, ...] | None = None
    #: Demos recorded (runs train on the first `demos`, or a run's own `RunSpec.demos`);
    #: None: `demos`.
    record_n: int | None = None
    #: Work subfolder shared with another budget (its demos and runs); None: the name.
    work_name: str | None = None
    #: `bpp-sim record --appearance` (`sim.appearance` options); "": the paper's scenes.
    appearance: str = ""
    #: First evaluation episode seed; None: bpp-eval's default, the test seeds. A validation
    #: budget names other seeds, and its evaluations are saved under their own names.
    eval_seed: int | None = None
    #: A sentence the table prints under its settings (what is particular to the budget).
    note: str = ""
    #: Reuse demos and runs made by other source code when their arguments match
    #: (`--any-code`: a new evaluation of runs trained earlier; evaluations still rerun).
    any_code: bool = False
    #: Torch threads a training run uses (`--threads`): 1 while `--jobs` runs share the
    #: cores; a run alone on the machine may take them all. Not part of a run's key.
    threads: int = 1

    @property
    def recorded(self) -> int:
        return self.record_n or self.demos


BUDGETS = {
    "tiny": Budget(3, 48, 2, "small", 5, tuple(TINY_MODEL), ("--max-steps", "100"), gate=False),
    "cpu": Budget(150, 32, 50, "small", train_flags=("--cameras", "/cam_top/image/compressed")),
    # What a user gets with no flags: bpp-sim's default 128 px, every camera, --preset small.
    "defaults": Budget(150, 128, 50, "small", styles=None),
    "full": Budget(200, 96, 50, "medium"),
    "shift": Budget(
        150,
        32,
        50,
        "small",
        train_flags=("--cameras", "/cam_top/image/compressed"),
        styles=None,
        shifts=shift_report.SHIFTS,
        # Longest first (naive and ptp encode a window), so two jobs finish together.
        runs=("naive", "naive_s1", "ptp", "oracle", "current", "bpp", "bpp_s1"),
        record_n=450,  # Table B trains on 50, 150 and 450 of these
    ),
}
#: The oracle gate of the tasks whose details a 32 px frame loses (the digit caps): the
#: preset a user gets, every camera, with colour-coded caps and the keypad camera.
BUDGETS["gate"] = Budget(
    150, 32, 50, "small", styles=None, runs=("oracle",), appearance="colour_caps,keypad_camera"
)
#: The password gate's appearance with demos of the original script alone (no aborted
#: approaches to a wrong button, one pace): is the gate's shortfall the mix of operators?
BUDGETS["gate_steady"] = replace(BUDGETS["gate"], styles="original")
#: The oracle gate of a task without appearance options (ingredient_insertion): every
#: camera at 32 px, the training mix, the small preset.
BUDGETS["gate_plain"] = Budget(150, 32, 50, "small", styles=None, runs=("oracle",))
#: The same at 48 px, recorded and trained (a lemon spans 2-3 px of the top camera, not 1-2).
BUDGETS["gate48"] = Budget(
    **{**asdict(BUDGETS["gate_plain"]), "image_size": 48, "train_flags": ("--image-size", "48")}
)
#: The password gate with the keypad camera alone at 64 px, where a 32 px frame's single image token
#: per camera becomes a 2x2 grid of tokens (the keypad's layout is shuffled per episode).
BUDGETS["gate64"] = Budget(
    **{
        **asdict(BUDGETS["gate"]),
        "image_size": 64,
        "train_flags": ("--cameras", "/cam_keypad/image/compressed", "--image-size", "64"),
    }
)
#: The password gate with spatial image tokens: the encoder at output stride 8 gives a 32 px
#: frame a 4x4 grid of tokens, so where a coloured cap sits stays in the tokens.
BUDGETS["gate_spatial"] = Budget(
    **{**asdict(BUDGETS["gate"]), "train_flags": ("--feature-stride", "8")}
)
#: ... and with the keypad camera alone (the fixed camera on the keypad, 16 tokens at 32 px):
#: where a cap's colour sits is a token's place, the lookup an attention over 16 tokens.
BUDGETS["gate_spatial_keypad"] = Budget(
    **{
        **asdict(BUDGETS["gate"]),
        "train_flags": ("--cameras", "/cam_keypad/image/compressed", "--feature-stride", "8"),
    }
)
#: ... and with the keypad camera's pixels as linear patch tokens (`--image-encoder patch`,
#: ViT's patch embedding): nothing is pooled or rectified before the transformer, so the
#: layout a linear read of the raw frame finds (benchmarks/layout_feature_probe.py) reaches
#: attention. The patch side is the run's (`oracle_32k_p4`: 4 px, an 8x8 grid of tokens).
BUDGETS["gate_patch_keypad"] = Budget(
    **{
        **asdict(BUDGETS["gate"]),
        "train_flags": ("--cameras", "/cam_keypad/image/compressed", "--image-encoder", "patch"),
        "runs": ("oracle_32k_p4", "oracle_32k_p8"),
    }
)
#: The runs naive_select chooses among (naive_clock is shown beside them).
CANDIDATES = ("naive", "naive_paper", "naive_w8", "naive_w4")
#: Seeds of the in-distribution validation episodes: apart from the demos' and the test seeds.
VALIDATION_SEED = 300_000
#: Naive's window chosen on in-distribution validation success (`--shift none`, seeds
#: VALIDATION_SEED on): the candidates all replicate-pad (no clock); `naive_clock` is
#: evaluated beside them for the reader and is not eligible (its padding is the clock).
BUDGETS["naive_select"] = Budget(
    **{
        **asdict(BUDGETS["shift"]),
        "shifts": ("none",),
        "runs": (*CANDIDATES, "naive_clock"),
        "work_name": "shift",
        "eval_seed": VALIDATION_SEED,
    }
)
#: Detection latency against pacing (the latency plot): bpp trained and evaluated matched at
#: Delta = 0, 1, 2, 3 s on the shift budget's demos (the training mix, today's pacing) ...
BUDGETS["latency"] = Budget(
    **{
        **asdict(BUDGETS["shift"]),
        "shifts": ("none",),
        "runs": ("bpp_d1", "bpp_d2", "bpp_d3", "bpp", "bpp_s1"),
        "work_name": "shift",
    }
)
#: ... and on demos in the `dwell` pacing, which waits 2.5-3.5 s after every press (an
#: ablation: the decision a keyframe informs comes seconds later).
BUDGETS["latency_dwell"] = replace(
    BUDGETS["latency"],
    styles="dwell",
    record_n=None,
    runs=("bpp_d3", "bpp", "bpp_d2", "bpp_d1"),
    work_name="latency_dwell",
)
#: ... at 16,000 steps, where bpp at 0 s learns today's pacing (the runs are named apart,
#: so the 8,000-step ones stay).
BUDGETS["latency_dwell_long"] = replace(
    BUDGETS["latency_dwell"],
    runs=("bpp_d3_long", "bpp_long", "bpp_d2_long", "bpp_d1_long"),
    note="Every run trains 16,000 steps on 150 demos in the `dwell` pacing.",
)
#: Table A at 16,000 steps, where the oracle passes its gate (0.94 on every shift at 16k,
#: 0.74 at 8k): naive with its validation-chosen 8 s window and bpp, two seeds each.
BUDGETS["shift_long"] = Budget(
    **{
        **asdict(BUDGETS["shift"]),
        "runs": (
            "naive_w8_long",
            "bpp_long",
            "naive_w8_long_s1",
            "bpp_long_s1",
            "oracle_long",
            "current_long",
            "ptp_long",
            "ptp_long_s1",
        ),
        "work_name": "shift",
        "note": "Every run trains 16,000 steps. The naive row is naive with the 8 s window "
        "(1 s stride, replicate padding) that `--budget naive_select` chose on "
        "in-distribution validation seeds.",
    }
)
#: The latency plot on today's pacing at 16,000 steps, where bpp at 0 s learns the task
#: (0.72 over two seeds; 0.32 at 8,000 steps, too low to show a fall).
BUDGETS["latency_long"] = replace(
    BUDGETS["latency"],
    runs=("bpp_d2_long", "bpp_d1_long", "bpp_d3_long", "bpp_long", "bpp_long_s1"),
    note="Every run trains 16,000 steps; bpp_long and bpp_long_s1 are Table A's bpp at 0 s.",
)
#: Table A on ingredient_insertion_easy at 16,000 steps, on gate_plain's demos and runs
#: (the training mix of styles, every camera at 32 px), two seeds of bpp and naive (one of
#: current: `--runs ...,current_long_s1` adds its second). naive keeps its
#: default window: no window was chosen on this task's validation seeds.
BUDGETS["ingredient_shift"] = replace(
    BUDGETS["gate_plain"],
    shifts=shift_report.SHIFTS,
    runs=(
        "naive_long",
        "naive_long_s1",
        "bpp_long",
        "bpp_long_s1",
        "current_long",
        "oracle_long",
    ),
    work_name="gate_plain",
    note="Every run trains 16,000 steps on ingredient_insertion_easy's 150 demos (all "
    "cameras at 32 px). The naive row is naive with its default window (covering the "
    "90th-percentile demo, the task's stride); unlike variable_password's, no window was "
    "chosen on validation seeds.",
)
#: Table B, data efficiency: naive and bpp trained on 50, 150 and 450 of the shift budget's
#: demos (the 150 runs are Table A's first seeds), in distribution and on handover.
BUDGETS["data"] = Budget(
    **{
        **asdict(BUDGETS["shift"]),
        "shifts": ("none", "handover"),
        "runs": ("naive_n450", "naive_n50", "bpp_n450", "bpp_n50", "naive", "bpp"),
        "work_name": "shift",
    }
)


@dataclass(frozen=True)
class RunSpec:
    """One training run: a method with extra flags, and the detector latencies (s) it is
    evaluated at (None: bpp-eval's default, the run's own Delta)."""

    name: str
    method: str
    flags: tuple[str, ...] = ()
    latencies: tuple[float | None, ...] = (None,)
    #: Run (of the same task, trained in the first phase) whose image encoders this one
    #: starts from, frozen: the paper's frozen-encoder ablation (its appendix Table 3).
    frozen_from: str | None = None
    #: The Table A row whose seeds this run pools into (None: its own name).
    pool: str | None = None
    #: Train on the first N recorded demos (None: the budget's `demos`).
    demos: int | None = None
    #: Training steps (None: the budget's, else its preset's).
    steps: int | None = None


#: bpp-train flags of keypoint image tokens at stride 4 (an 8x8 map of a 32 px frame).
KEYPOINTS = ("--image-pool", "keypoints", "--feature-stride", "4")

RUNS: tuple[RunSpec, ...] = (
    RunSpec("oracle", "oracle"),
    RunSpec("current", "current"),
    RunSpec("naive", "naive"),
    RunSpec("ptp", "ptp"),
    # bpp's default Delta follows the labeling detector: 0 s for the stub's sim labels.
    RunSpec("bpp", "bpp", latencies=(None, 3.0)),
    RunSpec("bpp_d3", "bpp", ("--latency", "3"), latencies=(None, 0.0)),
    RunSpec("bpp_d1", "bpp", ("--latency", "1")),
    RunSpec("bpp_d2", "bpp", ("--latency", "2")),
    RunSpec("naive_frozen", "naive", frozen_from="current"),
    # Second training seeds, pooled with the first in Table A.
    RunSpec("naive_s1", "naive", ("--seed", "1"), pool="naive"),
    RunSpec("bpp_s1", "bpp", ("--seed", "1"), latencies=(None, 3.0), pool="bpp"),
    # Ablations: naive with the validity vector (the elapsed-time clock), bpp without the
    # keyframe-count vector.
    RunSpec("naive_clock", "naive", ("--history-pad", "mask")),
    RunSpec("bpp_nocount", "bpp", ("--no-keyframe-count-cond",)),
    # Naive's window candidates (budget naive_select): the task's table (for the password
    # tasks 4 s at a 1 s stride, the same window as naive_w4), and 8 s and 4 s at the data
    # window's 1 s stride.
    RunSpec("naive_paper", "naive", ("--history-window", "paper")),
    RunSpec("naive_w8", "naive", ("--history-horizon", "8")),
    RunSpec("naive_w4", "naive", ("--history-horizon", "4")),
    # The oracle at twice the preset's steps: is the gate's shortfall the training budget?
    RunSpec("oracle_long", "oracle", steps=16_000),
    # The fixed_password gate at two and three times that (the control learns its lookup
    # by 32,000 steps; 48,000 is about 50 min alone here, inside the gate's hour).
    RunSpec("oracle_32k", "oracle", steps=32_000),
    RunSpec("oracle_48k", "oracle", steps=48_000),
    # Linear patch tokens of 4 and 8 px (budget gate_patch_keypad gives --image-encoder).
    RunSpec("oracle_32k_p4", "oracle", ("--feature-stride", "4"), steps=32_000),
    RunSpec("oracle_32k_p8", "oracle", ("--feature-stride", "8"), steps=32_000),
    RunSpec("oracle_48k_p4", "oracle", ("--feature-stride", "4"), steps=48_000),
    RunSpec("oracle_64k_p4", "oracle", ("--feature-stride", "4"), steps=64_000),
    RunSpec("oracle_96k_p4", "oracle", ("--feature-stride", "4"), steps=96_000),
    # ... and twice as wide (d_model 128): does width speed the layout lookup?
    RunSpec(
        "oracle_32k_p4_wide", "oracle", ("--feature-stride", "4", "--d-model", "128"), steps=32_000
    ),
    # The oracle with its image encoders left at their random initialisation, frozen: does
    # training the encoder lose what a random one keeps (a shuffled keypad's layout)?
    RunSpec("oracle_32k_random_frozen", "oracle", ("--freeze-encoder",), steps=32_000),
    RunSpec("oracle_48k_random_frozen", "oracle", ("--freeze-encoder",), steps=48_000),
    RunSpec("bpp_long", "bpp", steps=16_000, pool="bpp"),
    RunSpec("naive_long", "naive", steps=16_000, pool="naive"),
    # Table A at the steps where the oracle passes its gate (budget shift_long): naive with
    # the window naive_select chose on validation (8 s), two training seeds each. Their rows
    # pool as "naive" and "bpp", so the pre-registered rule reads them.
    RunSpec("naive_w8_long", "naive", ("--history-horizon", "8"), steps=16_000, pool="naive"),
    RunSpec(
        "naive_w8_long_s1",
        "naive",
        ("--history-horizon", "8", "--seed", "1"),
        steps=16_000,
        pool="naive",
    ),
    RunSpec("bpp_long_s1", "bpp", ("--seed", "1"), steps=16_000, pool="bpp"),
    RunSpec("current_long", "current", steps=16_000, pool="current"),
    RunSpec("current_long_s1", "current", ("--seed", "1"), steps=16_000, pool="current"),
    # naive_long's second seed (ingredient_insertion_easy's in-distribution rows).
    RunSpec("naive_long_s1", "naive", ("--seed", "1"), steps=16_000, pool="naive"),
    RunSpec("ptp_long", "ptp", steps=16_000),
    RunSpec("ptp_long_s1", "ptp", ("--seed", "1"), steps=16_000, pool="ptp_long"),
    # The oracle with a twice as wide model (d_model 128): is the password gate capacity?
    RunSpec("oracle_wide", "oracle", ("--d-model", "128")),
    RunSpec("oracle_wide_long", "oracle", ("--d-model", "128"), steps=16_000),
    # The oracle with keypoint image tokens (a spatial softmax over an 8x8 map of a 32 px
    # frame): is the gate's shortfall where things are in the frame?
    RunSpec("oracle_kp", "oracle", KEYPOINTS),
    RunSpec("oracle_kp_long", "oracle", KEYPOINTS, steps=16_000),
    # The latency plot at 16,000 steps (budget latency_long), beside bpp_long at 0 s.
    RunSpec("bpp_d1_long", "bpp", ("--latency", "1"), steps=16_000),
    RunSpec("bpp_d2_long", "bpp", ("--latency", "2"), steps=16_000),
    RunSpec("bpp_d3_long", "bpp", ("--latency", "3"), latencies=(None, 0.0), steps=16_000),
    # Table B: the same methods on fewer and more demos.
    RunSpec("naive_n50", "naive", demos=50),
    RunSpec("bpp_n50", "bpp", demos=50),
    RunSpec("naive_n450", "naive", demos=450),
    RunSpec("bpp_n450", "bpp", demos=450),
)


def patch_table_runs(steps: int) -> tuple[RunSpec, ...]:
    """fixed_password's Table A with 4 px linear patch tokens at `steps` (budget
    `password_shift_{steps // 1000}k`; the steps of a gate run `oracle_{k}k_p4`): bpp and naive
    with two training seeds, current with one. Naive's window is the paper's for the password
    tasks (4 s at a 1 s stride): no window was chosen on this task's validation seeds, and
    the data window (28 slots of a 27 s demo) trains at a seventh of bpp's speed here.
    bpp shuffles its samples plainly, as every other row does (`--episode-group 1`, not the
    small preset's 8): with patch tokens grouping saves 6% of a step (207 against 221 ms
    median, one thread) and puts 4 keypad layouts in a batch of 32 instead of up to 32, and
    with it bpp's held-out chunk error stayed at 20-21 mm from step 8,000 to 21,000 while
    the oracle's and naive's fell to 16 and 15 mm (docs/sim_table.md)."""
    stride = ("--feature-stride", "4")
    naive = (*stride, "--history-window", "paper")
    bpp = (*stride, "--episode-group", "1")
    tag = f"{steps // 1000}k_p4"
    return (
        RunSpec(f"bpp_{tag}", "bpp", bpp, steps=steps, pool="bpp"),
        RunSpec(f"naive_paper_{tag}", "naive", naive, steps=steps, pool="naive"),
        RunSpec(f"bpp_{tag}_s1", "bpp", (*bpp, "--seed", "1"), steps=steps, pool="bpp"),
        RunSpec(
            f"naive_paper_{tag}_s1", "naive", (*naive, "--seed", "1"), steps=steps, pool="naive"
        ),
        RunSpec(f"current_{tag}", "current", stride, steps=steps, pool="current"),
    )


_TABLE_STEPS = (32_000, 48_000, 64_000, 96_000)
RUNS += tuple(spec for steps in _TABLE_STEPS for spec in patch_table_runs(steps))
for _steps in _TABLE_STEPS:
    BUDGETS[f"password_shift_{_steps // 1000}k"] = replace(
        BUDGETS["gate_patch_keypad"],
        shifts=shift_report.SHIFTS,
        runs=(
            *(spec.name for spec in patch_table_runs(_steps)),
            f"oracle_{_steps // 1000}k_p4",
        ),
        work_name="gate_patch_keypad",
        note=f"Every run trains {_steps:,} steps on fixed_password's 150 demos (colour caps, "
        "the keypad camera alone at 32 px as 4 px linear patch tokens). The naive row is "
        "naive with the paper's window for the password tasks (4 s at a 1 s stride); no window "
        "was chosen on this task's validation seeds.",
    )

#: The runs of a budget without its own list; every other run (ablations, extra seeds,
#: longer training, the studies' candidates) runs only when --runs or the budget names it.
STANDARD = ("oracle", "current", "naive", "ptp", "bpp", "bpp_d3")
#: What Table A calls a run: the stub's keyframes are the simulator's truth.
LABELS = {
    "bpp": "bpp (oracle keyframes)",
    "bpp_nocount": "bpp, no count vector (oracle keyframes)",
    "naive_clock": "naive with the clock (validity vector)",
}
