"""Running episodes and recording them: traces, configs, metrics, experiments."""
