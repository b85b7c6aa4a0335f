"""Writing what cbfgen produces: crash-safe files and folders (:mod:`.atomic`), CSV text
(:mod:`.csvtext`), figures (:mod:`.plots`) and progress bars (:mod:`.progress`)."""
