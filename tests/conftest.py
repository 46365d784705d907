import os
from pathlib import Path

import pytest
import torch

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")
torch.set_num_threads(1)

TESTS = Path(__file__).resolve().parent
"""The tests directory (the keys of :data:`SLOW_TESTS` are relative to it)."""

SLOW_TESTS: dict[str, tuple[str, ...]] = {
    "core/test_collision.py": ("test_compiled_collision_list_matches_the_eager_test",),
    "core/test_native.py": (
        "test_collision_kernel_on_a_crashing_rollout",
        "test_compiled_engine_calls_the_kernels_and_matches_the_compiled_torch_engine",
        "test_kernels_make_the_torch_decisions_on_engine_states",
        "test_native_rollouts_are_the_torch_rollouts",
        "test_without_the_library_the_engine_runs_the_torch_code",
    ),
    "core/test_road.py": ("test_projection_after_a_move_finds_the_nearest_point_of_the_wide_search",),
    "core/test_traffic.py": (
        "test_a_car_stopped_in_the_junction_waits_for_a_crossing_car",
        "test_highway_traffic_changes_lanes_without_collisions",
        "test_intersection_traffic_has_no_collisions_or_gridlock",
    ),
    "core/test_spawn.py": ("test_dense_learned_spawns_place_the_sparse_spawns_cars",),
    "envs/test_compile.py": (
        "test_compiled_collision_list_finds_the_dense_hits",
        "test_compiled_crossing_list_makes_the_dense_decisions",
        "test_compiled_engine_compiles_once_on_large_batches",
        "test_compiled_engine_matches_eager_and_is_deterministic",
        "test_compiled_engine_on_a_large_batch_follows_the_eager_one",
        "test_compiled_engine_state_has_the_eager_layout",
        "test_compiled_engine_with_realized_pair_inputs_matches_eager",
        "test_compiled_engines_of_other_shapes_stay_compiled",
        "test_compiled_engines_share_their_graphs",
        "test_compiled_env_passes_the_parallel_api_test",
        "test_compiled_highway_makes_the_eager_lane_changes",
        "test_compiled_spawns_place_the_eager_cars",
        "test_realize_computes_a_buffer_only_under_compile",
        "test_shared_graphs_keep_each_engines_constants",
    ),
    "envs/test_pettingzoo.py": (
        "test_seed_and_aec_api",
        "test_whole_episodes_are_bit_identical_for_a_seed",
    ),
    "explain/test_explain_report.py": (
        "test_cli_end_to_end_with_fake_env",
        "test_cli_real_engine",
        "test_cli_rejects_bad_arguments",
        "test_cli_shipped_highway_policy",
        "test_report_files_and_content",
        "test_report_with_a_dead_neighbour_slot_writes_strict_json",
    ),
    "policies/test_policy_engine.py": (
        "test_a_failing_compiler_is_a_clear_error",
        "test_compiled_training_engine_resumes_exactly",
        "test_pettingzoo_eval_mean_speed_is_over_the_kept_trips",
        "test_train_cli_and_resume_flags",
        "test_training_smoke_resume_and_eval",
    ),
    "policies/test_policy_imitation.py": (
        "test_class_balanced_dagger_raises_the_rare_actions_probability",
        "test_dagger_on_meta_actions_learns_the_expert_labels",
        "test_dagger_resets_the_worlds_every_n_policy_iterations",
        "test_meta_expert_brakes_before_it_changes_lanes",
        "test_meta_expert_drives_the_highway_safely",
        "test_resume_on_the_real_engine_continues_exactly",
        "test_run_interrupted_during_dagger_resumes_exactly",
        "test_same_seed_same_imitation",
        "test_training_with_imitation_is_recorded_and_not_repeated_on_resume",
        "test_validation_keeps_the_best_policy_and_leaves_the_curve_alone",
        "test_yield_violation_counts_running_a_hold_and_never_the_scripted_driver",
    ),
    "policies/test_policy_pretrained.py": (
        "test_evaluation_takes_a_numpy_seed",
        "test_pretrained_highway_policy_drives_dense_traffic_without_crashing",
        "test_pretrained_intersection_policy_crosses_without_crashing",
    ),
    "policies/test_policy_training.py": ("test_pool_run_extended_by_resume_draws_what_an_unbroken_run_draws",),
    "test_bench.py": (
        "test_bench_memory_in_a_fresh_process",
        "test_bench_pettingzoo_in_a_fresh_process",
        "test_bench_training_in_a_fresh_process",
    ),
    "test_cli.py": (
        "test_demo_writes_its_recording",
        "test_python_dash_m_mazone_is_the_mazone_command",
        "test_sigterm_ends_a_recording_like_ctrl_c",
    ),
    "test_vector.py": ("test_shapes_and_respawn",),
}
"""The ``slow`` tests of the files whose tests are edited on other branches, by file and test
function (every parametrization), marked here instead of by ``@pytest.mark.slow`` at the test.
``pytest -m "not slow"`` deselects them (and the tests marked at the test) for the fast tier."""


@pytest.hookimpl(tryfirst=True)  # before ``-m`` deselects by marker
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark :data:`SLOW_TESTS` ``slow``; a listed name its file no longer defines is an error
    (a renamed test would silently join the fast tier)."""
    checked: set[str] = set()
    for item in items:
        path = item.path.resolve()
        if not path.is_relative_to(TESTS):
            continue
        rel = path.relative_to(TESTS).as_posix()
        names = SLOW_TESTS.get(rel, ())
        if not names:
            continue
        if rel not in checked:
            checked.add(rel)
            gone = [n for n in names if not hasattr(item.module, n)]
            if gone:
                raise pytest.UsageError(f"tests/conftest.py SLOW_TESTS names tests {rel} does not define: {gone}")
        if getattr(item, "originalname", item.name) in names:
            item.add_marker(pytest.mark.slow)
