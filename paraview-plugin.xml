<ServerManagerConfiguration>
  <ProxyGroup name="filters">
    <SourceProxy name="AdaptiveTetrahedralReduction"
                 class="vtkAdaptiveTetrahedralReduction"
                 label="Adaptive Tetrahedral Reduction">
      <Documentation
          short_help="Reduce a volume to an adaptive tetrahedral grid (L2-best linear fit)."
          long_help="Turns image data into a conforming, adaptively refined tetrahedral grid.">
        The volume is split into a coarse Kuhn tetrahedrization of its box, which is refined by
        conforming bisection where a local error estimator says so, and the vertex values are
        the least-squares (L2) best linear approximation of the voxel data (Lürig, Grosso,
        Ertl, Implicit Adaptive Volume Ray-Casting). Refinement stops at the target number of
        tetrahedra, the target relative RMS error or the maximum level, whichever comes first.
      </Documentation>
      <InputProperty name="Input" command="SetInputConnection">
        <ProxyGroupDomain name="groups">
          <Group name="sources"/>
          <Group name="filters"/>
        </ProxyGroupDomain>
        <DataTypeDomain name="input_type">
          <DataType value="vtkImageData"/>
        </DataTypeDomain>
        <InputArrayDomain name="input_array" attribute_type="point" number_of_components="1"/>
        <Documentation>Image data with a one-component point array.</Documentation>
      </InputProperty>
      <StringVectorProperty name="SelectInputScalars"
                            label="Scalars"
                            command="SetInputArrayToProcess"
                            number_of_elements="5"
                            element_types="0 0 0 0 2"
                            animateable="0">
        <ArrayListDomain name="array_list" attribute_type="Scalars"
                         input_domain_name="input_array">
          <RequiredProperties>
            <Property name="Input" function="Input"/>
          </RequiredProperties>
        </ArrayListDomain>
        <Documentation>The point array to approximate.</Documentation>
      </StringVectorProperty>
      <IdTypeVectorProperty name="TargetNumberOfTetrahedra"
                            command="SetTargetNumberOfTetrahedra"
                            number_of_elements="1"
                            default_values="200000">
        <IntRangeDomain name="range" min="0"/>
        <Documentation>Stop refining at about this many tetrahedra (0: no count target).</Documentation>
      </IdTypeVectorProperty>
      <DoubleVectorProperty name="TargetRelativeError"
                            command="SetTargetRelativeError"
                            number_of_elements="1"
                            default_values="0">
        <DoubleRangeDomain name="range" min="0" max="1"/>
        <Documentation>Stop refining once the RMS error divided by the data range is at most
        this (0: no error target).</Documentation>
      </DoubleVectorProperty>
      <IntVectorProperty name="MaximumLevel"
                         command="SetMaximumLevel"
                         number_of_elements="1"
                         default_values="30">
        <IntRangeDomain name="range" min="0" max="60"/>
        <Documentation>Maximum number of bisection levels below the coarse mesh.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="FitMethod"
                         command="SetFitMethod"
                         number_of_elements="1"
                         default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Least squares (L2)"/>
          <Entry value="1" text="Sampling"/>
        </EnumerationDomain>
        <Documentation>How vertex values are computed.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="MeshingStrategy"
                         command="SetMeshingStrategy"
                         number_of_elements="1"
                         default_values="0">
        <EnumerationDomain name="enum">
          <Entry value="0" text="Bisection"/>
          <Entry value="1" text="TetGen Delaunay"/>
        </EnumerationDomain>
        <Documentation>How the mesh is built: conforming bisection of a Kuhn mesh, or
        error-driven vertices tetrahedralized by TetGen.</Documentation>
      </IntVectorProperty>
      <IntVectorProperty name="OmitEmptyCells"
                         command="SetOmitEmptyCells"
                         number_of_elements="1"
                         default_values="0">
        <BooleanDomain name="bool"/>
        <Documentation>Leave out cells where the data lies outside the keep range.</Documentation>
      </IntVectorProperty>
      <DoubleVectorProperty name="KeepRange"
                            command="SetKeepRange"
                            number_of_elements="2"
                            default_values="1 1e+299">
        <Documentation>Scalar range of interest for Omit Empty Cells.</Documentation>
        <Hints>
          <PropertyWidgetDecorator type="GenericDecorator" mode="visibility"
                                   property="OmitEmptyCells" value="1"/>
        </Hints>
      </DoubleVectorProperty>
      <Hints>
        <ShowInMenu category="TetraCast"/>
      </Hints>
    </SourceProxy>
  </ProxyGroup>
</ServerManagerConfiguration>
