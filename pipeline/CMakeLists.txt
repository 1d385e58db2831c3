# Pipeline: stages, keyframe database, confidence sharing, map store, sinks.
