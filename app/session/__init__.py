"""The workflows on top of a running service: per-operator calibration and starting a retrain. Each takes the
`TeleopService` and reaches it through its public members (`service.demonstrations` plays the takes); `app.recording`
below only reads and writes the files."""
