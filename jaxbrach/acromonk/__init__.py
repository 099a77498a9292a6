"""AcroMonk, a real two-link brachiator (DFKI): its hardware logs, its robot and ladder, torque
replay and the identification of its parameters from the logs (docs/acromonk.md)."""
