"""Running episodes and recording them: traces, configs, metrics, evaluation runs and the paper's sweeps."""
