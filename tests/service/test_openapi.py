"""The OpenAPI document says what the service really answers (item 5 of issue 12) and the store's
answers say what happened (item 6)."""

from __future__ import annotations

import re

import sample_meshes as sm

PROBLEM = {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}


def _operations(document: dict):  # type: ignore[no-untyped-def]
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            yield path, method, operation


def test_every_error_is_documented_as_a_problem(client) -> None:
    document = client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    assert "HTTPValidationError" not in schemas
    assert set(schemas["Problem"]["required"]) == {"type", "title", "status", "detail"}
    for path, method, operation in _operations(document):
        for code, answer in operation["responses"].items():
            if code.startswith("4"):
                assert answer["content"] == PROBLEM, (path, method, code)


def test_routes_list_only_the_errors_they_can_give(client) -> None:
    document = client.get("/openapi.json").json()
    codes = {
        (path, method): {c for c in op["responses"] if c.startswith("4")}
        for path, method, op in _operations(document)
    }
    assert codes[("/health", "get")] == set()
    assert codes[("/objects/{object_id}", "get")] == {"404", "422"}
    assert codes[("/objects", "get")] == {"422"}
    assert codes[("/parts", "post")] == {"401", "413", "415", "422"}
    assert codes[("/transfer", "post")] == {"413", "415", "422"}


def test_heavy_routes_document_503_as_a_problem_and_health_its_degraded_body(client) -> None:
    document = client.get("/openapi.json").json()
    paths = document["paths"]
    for path in ("/parts", "/segment", "/grasps", "/transfer", "/grasps/evaluate", "/transfer/view"):
        assert paths[path]["post"]["responses"]["503"]["content"] == PROBLEM, path
    degraded = paths["/health"]["get"]["responses"]["503"]["content"]["application/json"]["schema"]
    assert degraded == {"$ref": "#/components/schemas/HealthOut"}
    health = document["components"]["schemas"]["HealthOut"]["properties"]
    assert health["status"]["enum"] == ["ok", "degraded"]


def test_writes_carry_the_bearer_scheme_for_swaggers_authorize(client) -> None:
    document = client.get("/openapi.json").json()
    assert document["components"]["securitySchemes"]["bearer"]["scheme"] == "bearer"
    secured = {(p, m) for p, m, op in _operations(document) if op.get("security")}
    assert secured == {
        ("/parts", "post"),
        ("/objects/{object_id}", "delete"),
        ("/objects/{object_id}/grasps", "post"),
        ("/grasps/{grasp_id}/outcomes", "post"),
        ("/parts/{part_id}/tags", "put"),
        ("/parts/{part_id}/tags", "post"),
        ("/grasps/{grasp_id}/tags", "put"),
        ("/grasps/{grasp_id}/tags", "post"),
        ("/grippers", "post"),
        ("/grippers/{name}", "delete"),
    }


def test_fields_are_typed_enumerated_and_described(client) -> None:
    document = client.get("/openapi.json").json()
    schemas = document["components"]["schemas"]
    grasp = schemas["TransferGraspOut"]["properties"]
    assert grasp["origin"]["enum"] == ["transferred", "adapted", "planned"]  # main added 'adapted'
    assert "fidelity" in grasp
    assert grasp["contacts"]["minItems"] == grasp["contacts"]["maxItems"] == 2
    assert grasp["contacts"]["items"]["minItems"] == grasp["contacts"]["items"]["maxItems"] == 3
    assert "atan(mu)" in grasp["quality"]["description"]
    assert "'paper'" in schemas["MatchOut"]["properties"]["distance"]["description"]
    assert schemas["ObjectOut"]["properties"]["format"]["enum"] == ["stl", "obj", "ply", "off", "glb"]
    assert schemas["ObjectOut"]["examples"]
    body = document["paths"]["/transfer"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]
    form = schemas[body["$ref"].split("/")[-1]]["properties"]
    assert form["method"]["enum"] == ["gtp", "paper"]
    parts_body = document["paths"]["/parts"]["post"]["requestBody"]["content"]["multipart/form-data"]
    parts_form = schemas[parts_body["schema"]["$ref"].split("/")[-1]]
    assert "name" in parts_form["required"] and parts_form["properties"]["name"]["description"]
    summaries = [op["summary"] for _, _, op in _operations(document)]
    assert not [s for s in summaries if re.fullmatch(r"(Get|Post|Delete) [A-Z].*", s)]


def test_an_unknown_method_is_a_problem_naming_the_choices(client) -> None:
    files = {"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))}
    response = client.post("/transfer", files=files, data={"method": "magic"})
    assert response.status_code == 422
    assert response.headers["content-type"] == "application/problem+json"
    assert "gtp" in response.json()["detail"] and "paper" in response.json()["detail"]


def test_the_same_bytes_again_say_they_were_stored_before(client) -> None:
    files = {"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))}
    first = client.post("/parts", files=files, data={"name": "first", "grasps_per_part": 2})
    assert first.status_code == 201 and first.json()["stored_before"] is False
    again = client.post("/parts", files=files, data={"name": "second", "grasps_per_part": 2})
    assert again.status_code == 200 and again.json()["stored_before"] is True
    assert again.json()["object"]["name"] == "first"
    assert again.headers["location"] == f"/objects/{first.json()['object']['id']}"


def test_created_at_is_utc_with_its_zone(client) -> None:
    files = {"mesh": ("c.stl", sm.export(sm.capsule(), "stl"))}
    client.post("/parts", files=files, data={"name": "c", "grasps_per_part": 1})
    created = client.get("/objects").json()[0]["created_at"]
    assert created.endswith("Z") or created.endswith("+00:00"), created


def test_objects_page_by_keyset_with_a_total_and_a_next_link(client) -> None:
    for i, mesh in enumerate((sm.capsule(), sm.box(), sm.capsule(height=0.2))):
        files = {"mesh": (f"m{i}.stl", sm.export(mesh, "stl"))}
        stored = client.post("/parts", files=files, data={"name": f"m{i}", "grasps_per_part": 1})
        assert stored.status_code == 201
    first = client.get("/objects", params={"limit": 2})
    assert first.headers["x-total-count"] == "3" and len(first.json()) == 2
    following = re.fullmatch(r'<(.+)>; rel="next"', first.headers["link"]).group(1)  # type: ignore[union-attr]
    second = client.get(following)
    assert [o["name"] for o in second.json()] == ["m2"]
    assert "link" not in second.headers  # a short page is the last one
    assert second.json()[0]["id"] > first.json()[-1]["id"]
