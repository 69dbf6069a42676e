"""System identification (paper section II-C): maneuver logs in, a boat parameter file out."""
