"""Meta-training data for the embedded model: in-context recomposition episodes."""

from dr_core.training.recipe import (
    RecipeError,
    TrainingEpisode,
    TrainingRecipe,
    leave_one_task_out,
    training_episodes,
)

__all__ = ["RecipeError", "TrainingEpisode", "TrainingRecipe", "leave_one_task_out", "training_episodes"]
