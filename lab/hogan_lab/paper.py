"""The main job (placeholder until the experiment pipeline lands)."""


def main() -> None:
    raise SystemExit("hogan-paper: not built yet")
