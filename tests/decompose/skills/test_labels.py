"""The skill-label grammar and the verb vocabulary."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dr_core.decompose.skills import SkillLabel, Vocabulary, default_vocabulary, format_plan, parse_plan
from dr_core.exceptions import SkillLabelError

VOCAB = default_vocabulary()


def test_parse_and_format():
    lab = SkillLabel.parse("Place[red_block, plate]")
    assert (lab.verb, lab.objects) == ("Place", ("red_block", "plate"))
    assert str(lab) == "Place[red_block, plate]"
    assert lab.movable == "red_block" and lab.target == "plate"
    assert str(SkillLabel.parse("  Grasp[ cup ]")) == "Grasp[cup]"  # spaces normalised


@pytest.mark.parametrize("text", ["insert[peg, hole]", "GRASP[cup]", "reach[cup]"])
def test_a_verb_in_another_letter_case_is_an_error_naming_the_valid_verbs(text):
    # The constrained grammar only emits the vocabulary's spelling; the parser must agree
    # rather than report "insert[...]" valid.
    with pytest.raises(SkillLabelError) as e:
        SkillLabel.parse(text)
    msg = str(e.value)
    right = text.split("[")[0].capitalize()
    assert f"Did you mean {right!r}?" in msg and "letter case" in msg
    assert "Valid verbs: " + ", ".join(VOCAB.names) in msg
    with pytest.raises(SkillLabelError, match="plan step 2: unknown verb 'grasp'"):
        parse_plan("Reach[cup], grasp[cup]")


def test_vocabulary_is_data_with_arities():
    for verb in [
        "Reach",
        "Move",
        "Grasp",
        "Release",
        "Place",
        "Push",
        "Pull",
        "Open",
        "Close",
        "Insert",
        "Lift",
        "Press",
        "Rotate",
        "Slide",
        "Stack",
        "Pour",
    ]:
        assert verb in VOCAB
    assert VOCAB["Place"].arity == (2,) and VOCAB["Place"].relational and VOCAB["Place"].carries
    assert VOCAB["Grasp"].arity == (1,) and VOCAB["Grasp"].gripper == "close"
    assert VOCAB.grasp_verb == "Grasp" and VOCAB.release_verb == "Release"


@pytest.mark.parametrize(
    "text, needle",
    [
        ("Fly[cup]", "unknown verb 'Fly'"),
        ("Grap[cup]", "Did you mean 'Grasp'?"),
        ("Place[cup]", "Place takes 2 object(s), got 1"),
        ("Grasp[cup, plate]", "Grasp takes 1 object(s), got 2"),
        ("Grasp[]", "empty object name"),
        ("Place[cup, ]", "empty object name"),
        ("Grasp cup", "bad brackets"),
        ("Grasp[cup", "bad brackets"),
        ("Grasp[[cup]]", "bad brackets"),
        ("Grasp[cup] now", "bad brackets"),
        ("[cup]", "missing verb"),
        ("", "empty skill label"),
        ("Grasp[red block]", "use underscores"),
        ("Move[a, b, c]", "1 or 2 object"),
    ],
)
def test_bad_labels_name_the_problem(text, needle):
    with pytest.raises(SkillLabelError) as e:
        SkillLabel.parse(text)
    assert needle in str(e.value)


def test_unknown_verb_lists_the_vocabulary():
    with pytest.raises(SkillLabelError) as e:
        SkillLabel.parse("Fly[cup]")
    assert "Valid verbs: Reach, Move, Grasp" in str(e.value)


def test_wrong_arity_shows_the_valid_form():
    with pytest.raises(SkillLabelError, match=r"valid form: Place\[obj1, obj2\]"):
        SkillLabel.parse("Place[cup]")


def test_provenance_is_not_part_of_equality():
    a = SkillLabel.parse("Grasp[cup]", source="vlm", labeled_at=1.0)
    b = SkillLabel.parse("Grasp[cup]", source="human", labeled_at=2.0)
    assert a == b and a.source == "vlm" and b.source == "human"
    assert SkillLabel.from_dict(a.to_dict()).source == "vlm"


names = st.from_regex(r"[a-z][a-z0-9_]{0,10}", fullmatch=True)


@given(st.sampled_from([v for v in VOCAB]), st.lists(names, min_size=1, max_size=2))
def test_round_trip(spec, objects):
    if len(objects) not in spec.arity:
        return
    text = f"{spec.name}[{', '.join(objects)}]"
    assert str(SkillLabel.parse(text)) == text


def test_plans_split_on_commas_arrows_and_lines():
    plan = parse_plan("Reach[a] -> Grasp[a], Place[a, b]\nRelease[a]")
    assert format_plan(plan) == "Reach[a], Grasp[a], Place[a, b], Release[a]"
    with pytest.raises(SkillLabelError, match="plan step 2: unknown verb"):
        parse_plan("Reach[a], Jump[a]")


def test_custom_vocabulary_from_toml(tmp_path):
    path = tmp_path / "verbs.toml"
    path.write_text(
        '[verbs.Grasp]\narity = [1]\ngripper = "close"\n'
        '[verbs.Release]\narity = [1]\ngripper = "open"\n'
        "[verbs.Wipe]\narity = [1, 2]\n"
    )
    vocab = Vocabulary.from_toml(path)
    assert str(SkillLabel.parse("Wipe[table, cloth]", vocab)) == "Wipe[table, cloth]"
    with pytest.raises(SkillLabelError, match="Valid verbs: Grasp, Release, Wipe"):
        SkillLabel.parse("Place[a, b]", vocab)


@pytest.mark.parametrize(
    "content, needle",
    [
        ("[verbs.Grasp]\narity = [3]\n", "arity must be a non-empty subset"),
        ("[verbs.Grasp]\narity = [1]\ncolour = 1\n", "unknown keys ['colour']"),
        ("[verbs.Wipe]\narity = [1]\n", "gripper = 'close'"),
        ("not toml [", "not valid TOML"),
    ],
)
def test_bad_vocabulary_files(tmp_path, content, needle):
    path = tmp_path / "v.toml"
    path.write_text(content)
    with pytest.raises(SkillLabelError) as e:
        Vocabulary.from_toml(path)
    assert needle in str(e.value)
