"""Pure building blocks shared by the cores (spec §1.2, §2)."""
