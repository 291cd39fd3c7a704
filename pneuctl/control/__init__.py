"""The paper's control chain, one block per module; pure: state in, state out, no clock, no I/O."""
