"""`bpp-view`: the browser app for reviewing and correcting VLM keyframes (viser)."""
