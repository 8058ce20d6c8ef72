"""rt: reward tweaking (Tessler & Mannor), an exact tabular toolkit and deep TD3 on MuJoCo."""

__version__ = "0.1.0"
