"""What leaves the tool for other programs and people: baked MatCaps,
lat-long environment maps, signature plots and the HTML library report."""
