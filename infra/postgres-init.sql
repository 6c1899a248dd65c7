-- MLflow's tracking database beside Prefect's (compose.yaml mounts this on first start).
CREATE DATABASE mlflow OWNER gesturebot;
