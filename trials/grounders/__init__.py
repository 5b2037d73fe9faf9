"""Optional grounders behind the front end's interface (OWLv2, AnyGrasp)."""
