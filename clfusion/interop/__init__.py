"""Interoperation with other libraries (Avalanche), imported only when used."""
