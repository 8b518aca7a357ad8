"""Jones' (1969) reduction: the condition equations for the attitude, the screening of readings,
the radii of the features, the checks of a site's states and the procedure that runs them."""
