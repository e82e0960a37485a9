"""The README's "You never lose an edit" and "Bad input changes nothing" say exactly what is guaranteed: every item
of those two lists names the tests that check it, here; an item without tests, or a test that no longer exists,
fails. (The tests themselves run in their own files.)"""

import re

from testdata import REPO_ROOT

# The first words of each README item -> the tests that check it ("file::test").
PROMISES = {
    "*Project Take* and *Build Model* ask first": [
        "test_live.py::test_project_take_invoked_over_edited_curves_keeps_a_backup"],
    "Every run of either, scripts included": [
        "test_live.py::test_project_and_build_again_keep_a_backup_and_restore_brings_the_edits_back",
        "test_model_ops.py::test_rebuild_replaces_cleanly"],
    "A backup is tagged with its model's stored id": [
        "test_trust.py::test_renaming_the_model_keeps_its_backups_and_restore_works",
        "test_trust.py::test_a_rebuild_keeps_the_model_id",
        "test_trust.py::test_renaming_the_model_keeps_its_bound_face",
        "test_trust.py::test_a_renamed_take_is_still_the_projected_one"],
    "*Restore Weights Backup* (Model panel)": [
        "test_live.py::test_project_and_build_again_keep_a_backup_and_restore_brings_the_edits_back"],
    "A refused edit (of a locked region": [
        "test_live.py::test_a_refused_locked_edit_keeps_live_mode_on_and_other_edits_propagate",
        "test_live.py::test_live_refuses_an_edit_past_the_slider_limit_until_it_is_undone",
        "test_trust.py::test_one_nan_key_with_live_on_is_refused_naming_curve_and_frame_and_the_snapshot_stays_sound"],
    "Live mode never creates an action": [
        "test_trust.py::test_nla_push_down_then_a_slider_drag_with_live_on_creates_no_action"],
    "Every operator validates first": [
        "test_operator_walk.py::test_no_operator_gives_a_traceback",
        "test_io_ops.py::test_bad_input_reports_error_and_changes_nothing"],
    "Take files: a corrupt or truncated file": [
        "test_io_ops.py::test_bad_input_reports_error_and_changes_nothing",
        "test_files_import.py::test_rates_blender_cannot_hold_are_refused_not_clamped",
        "test_files_import.py::test_frame_range_is_checked_from_the_header_before_decoding",
        "../core/test_mocap_hostile.py::test_sizes_that_disagree_are_refused",
        "../core/test_mocap_hostile.py::test_data_block_overlapping_the_parameters_is_refused",
        "../core/test_mocap_hostile.py::test_infinite_c3d_coordinate_is_refused_not_a_gap",
        "../core/test_mocap.py::test_truncated_c3d_is_reported",
        "test_trust.py::test_project_take_with_a_marker_linked_twice_is_a_clean_refusal"],
    "Models: a region with too few markers": [
        "test_model_ops.py::test_build_too_few_markers_in_a_region",
        "test_trust.py::test_build_names_a_marker_missing_in_every_frame",
        "test_model_ops.py::test_project_mismatched_labels_names_what_is_missing",
        "test_model_ops.py::test_build_gaps_refused_or_skipped",
        "test_damaged_model.py::test_damaged_model_gives_an_error_from_every_operator_and_the_handler"],
    "A NaN or Inf never travels": [
        "test_trust.py::test_one_nan_key_with_live_on_is_refused_naming_curve_and_frame_and_the_snapshot_stays_sound",
        "test_trust.py::test_a_nan_slider_value_with_live_on_is_refused_and_nothing_is_keyed",
        "test_trust.py::test_export_refuses_a_nan_marker_key_naming_marker_and_frame_and_writes_nothing",
        "test_trust.py::test_an_infinite_key_is_held_at_the_float_limit_and_bakes_as_the_viewport_plays_it"],
    "What the viewport plays is what bakes": [
        "test_trust.py::test_a_plain_projection_bakes_as_the_viewport_plays_it",
        "test_trust.py::test_an_additive_generator_modifier_bakes_as_the_viewport_plays_it",
        "test_trust.py::test_a_muted_shape_key_bakes_as_the_viewport_plays_it",
        "test_trust.py::test_a_muted_fcurve_bakes_as_the_viewport_plays_it",
        "test_trust.py::test_nla_push_down_then_bake_is_refused_naming_the_strip_and_how_to_proceed",
        "test_trust.py::test_an_action_over_an_nla_strip_is_refused_by_bake",
        "test_trust.py::test_a_driver_on_a_weight_is_refused_by_bake",
        "test_trust.py::test_nla_push_down_then_propagate_names_the_nla_not_a_lock",
        "test_trust.py::test_fit_curves_refuses_a_nan_key_and_an_nla_push_down",
        "test_trust_property.py::test_random_sequences_keep_locks_bake_playback_and_never_raise"],
    "A projection knows which state of its take": [
        "test_trust.py::test_remove_head_motion_after_project_take_refuses_the_bake_until_projected_again",
        "test_trust.py::test_a_marker_deleted_after_project_take_refuses_the_bake",
        "../core/test_validation.py::test_state_changes_name_each_change"],
    "A locked region never moves": [
        "test_live.py::test_live_edit_propagates_as_core_does_and_locked_regions_stay_bit_identical",
        "test_propagation.py::test_button_propagates_like_core_and_keeps_edits_and_locks",
        "test_propagation.py::test_button_refuses_an_edit_of_a_locked_region_and_changes_nothing",
        "test_trust.py::test_alt_d_duplicate_with_other_locks_refuses_live_edits_and_the_locked_forehead_stays",
        "test_trust.py::test_alt_d_duplicate_with_other_locks_refuses_the_propagate_button",
        "test_trust.py::test_alt_d_duplicate_with_the_same_locks_propagates_and_the_lock_holds",
        "test_trust_property.py::test_random_sequences_keep_locks_bake_playback_and_never_raise"],
    "Exported C3D, TRC and CSV files get the permissions": [
        "test_trust.py::test_exports_get_the_users_umask"],
}
SECTIONS = ("**You never lose an edit.**", "**Bad input changes nothing.**")


def readme_items() -> list[str]:
    """The items of the two sections, each joined onto one line."""
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    items = []
    for heading in SECTIONS:
        body = text[text.index(heading) + len(heading):]
        end = re.search(r"^(\*\*|## )", body, re.MULTILINE)     # the next paragraph heading or section
        for line in body[:end.start() if end else None].splitlines():
            if line.startswith("- "):
                items.append(line[2:])
            elif line.startswith("  ") and items:
                items[-1] += " " + line.strip()
    return items


def test_every_item_of_the_two_sections_names_its_tests():
    items = readme_items()
    assert len(items) == len(PROMISES) == 14
    unmapped = [item for item in items if not any(item.startswith(prefix) for prefix in PROMISES)]
    stale = [prefix for prefix in PROMISES if not any(item.startswith(prefix) for item in items)]
    assert not unmapped and not stale, (unmapped, stale)


def test_every_named_test_exists():
    here = REPO_ROOT / "tests" / "blender"
    missing = []
    for tests in PROMISES.values():
        assert tests
        for node in tests:
            path, name = node.split("::")
            source = (here / path).resolve().read_text(encoding="utf-8")
            if not re.search(rf"^def {re.escape(name)}\(", source, re.MULTILINE):
                missing.append(node)
    assert not missing
