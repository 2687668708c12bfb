"""`tracker align`: field set-up (survey, sightings, alignment solve)."""
