# MLflow store. MLFLOW_TRACKING_URI in the environment wins over `uri`.
uri: sqlite:///mlruns/mlflow.db
experiment: drone-racing
