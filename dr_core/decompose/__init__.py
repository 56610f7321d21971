"""Decompose: cut demonstrations into keyframes and label each segment with an atomic skill.

- ``keyframes``: the keyframe rule (gripper changes, motion stops, episode end);
- ``skills``: the skill vocabulary, labels, the gripper-transition rules and validation;
- ``annotation``: the annotators that propose labels (simulator state, VLM);
- ``importers``: demos brought from outside the suite (RLBench episodes).

The subpackages import nothing from here, so that ``decompose.skills`` (which the records
use) stays light.
"""
