"""Above the vehicle: the usv CLI, SITL orchestration, plots and offline harnesses."""
