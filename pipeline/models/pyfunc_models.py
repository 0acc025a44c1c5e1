"""MLflow model-from-code entry point: MLflow copies this file into every pyfunc model the
project logs and runs it when the model loads (nothing is unpickled); the model's own config
names the class (`pipeline.models.registry.MODEL_CLASSES`)."""

import mlflow

from pipeline.models.registry import RegisteredModel

mlflow.models.set_model(RegisteredModel())
