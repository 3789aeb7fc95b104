"""embody: teleoperate a redundant 7-DOF arm with a person's own arm through a learned latent space."""

__version__ = "0.1.0"
