"""The foundation every role shares; it imports no role."""
