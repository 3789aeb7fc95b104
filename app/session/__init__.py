"""The operator's workflows on a running service: demonstration takes, per-operator calibration and the retraining
it starts. Each owns its workflow and reaches the service through its public methods; `app.recording` below only
reads and writes the files."""
