"""The runner's predictions: `tenslab.predict` (below the model, which builds one), re-exported
here, where the runner's API has always offered them."""

from ..predict import Prediction, Predictor

__all__ = ["Prediction", "Predictor"]
