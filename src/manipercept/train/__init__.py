"""Training the built-in detector (``manipercept train-detector``): needs the ``train`` extra
(torch, torchvision); nothing else in the package imports it."""
