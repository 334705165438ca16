"""An example control law from outside impedance_controller: `passivity_law.law:PassivityLaw`, also the
entry point `passivity` of the group hogan.laws (docs/controller-interface.md, "Your own law (plugins)")."""
from .law import PassivityLaw

__all__ = ["PassivityLaw"]
