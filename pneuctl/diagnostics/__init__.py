"""Is this machine ready for the bench? `pneuctl doctor` (doctor.py): the machine's checks, then
the ones the configured driver declares."""
