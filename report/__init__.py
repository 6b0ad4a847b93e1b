"""The results, read back from run folders: ``dino report``'s tables and figures."""
