export {
  BoxGeometry, BufferGeometry, CircleGeometry, Color, DirectionalLight, DoubleSide,
  Float32BufferAttribute, Fog, Group, HemisphereLight, Line, LineBasicMaterial,
  LineSegments, MathUtils, Mesh, MeshBasicMaterial, MeshStandardMaterial,
  OctahedronGeometry, PCFShadowMap, PerspectiveCamera, PlaneGeometry, REVISION,
  Scene, ShapeUtils, SphereGeometry, TorusGeometry, Vector2, Vector3, WebGLRenderer,
} from "three";
export { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
export { LineMaterial } from "three/examples/jsm/lines/LineMaterial.js";
export { LineSegments2 } from "three/examples/jsm/lines/LineSegments2.js";
export { LineSegmentsGeometry } from "three/examples/jsm/lines/LineSegmentsGeometry.js";
