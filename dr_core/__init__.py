"""Decompose & Recompose: zero-shot cross-task manipulation by skill-augmented in-context learning.

The engine; the folders follow the method:

- decompose: ``keyframes``, ``skills`` (grammar, vocabulary, label rules), ``annotation``
  (ground-truth and VLM annotators), ``data`` (records and the library store);
- retrieve: ``planning`` (the planning agent), ``perception`` (visual encoders),
  ``retrieval`` (the dynamic and coverage-aware libraries);
- recompose: ``prompting`` (the skill-augmented ICL prompt and the reply parser), ``llm``,
  ``actions`` (the action codec), ``predictors``, ``rollout``;
- where actions run: ``envs`` (the MuJoCo suite, the RLBench adapter), ``robots`` (xArm6);
- around them: ``workspace`` (builds and shares everything), ``workbench`` (the dashboard's
  logic), ``viz`` (the viser view), ``importers``, ``config``, ``cli``.
"""

__version__ = "0.1.0"
