"""The service's routes, one APIRouter per module; service.http.app includes them in this order."""
