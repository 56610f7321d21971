"""Recompose: the skill-augmented ICL prompt, the predictors that query an LLM with it and
parse its discrete actions, and the LLM-free retargeting baseline.

- ``prompting``: the skill-augmented prompt, its observation text, the reply parser and the
  relative action style;
- ``predictors``: the ICL predictor (and its ablations), the retargeting baseline and the
  interface they share.
"""
