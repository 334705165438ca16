"""Analysis: the ideal model of fig. 2, metrics, figures, the per-bag analysis, the main job, animations."""
