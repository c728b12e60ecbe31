"""The supervisor role: the recorder process and its safety monitor."""
